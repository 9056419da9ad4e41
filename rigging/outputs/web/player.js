// ema-rig web player: the exported .glb and its sound in one page; the animation clock follows the audio clock.
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";

function b64bytes(s) {
  const bin = atob(s);
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out;
}

export function start(data) {
  const $ = (id) => document.getElementById(id);
  const canvas = $("view");
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xd8d8d8);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x666666, 2.2));
  const sun = new THREE.DirectionalLight(0xffffff, 1.5);
  sun.position.set(1, 1, 1);
  scene.add(sun);
  const camera = new THREE.PerspectiveCamera(30, 16 / 9, 0.001, 10);
  const audio = $("audio");
  const fps = data.fps || 25;
  const off = data.audioStart || 0;  // animation time of audio sample 0
  let mixer = null, action = null, duration = 0, playing = false, clockT = 0, lastWall = 0, centre = null, radius = 0.1;
  const state = { ready: false, errors: [] };
  window.emaPlayer = state;

  function setView(name) {
    if (!centre) return;
    // glTF is y-up, the face looks along +z (Blender's -y): sagittal = from the subject's left (+x)
    const dir = name === "oblique" ? new THREE.Vector3(0.75, 0.6, 1.0).normalize() : new THREE.Vector3(1, 0, 0);
    const dist = radius / Math.sin(THREE.MathUtils.degToRad(camera.fov / 2)) * 1.05;
    camera.position.copy(centre).addScaledVector(dir, dist);
    camera.up.set(0, 1, 0);
    camera.lookAt(centre);
    camera.near = dist / 50; camera.far = dist * 5; camera.updateProjectionMatrix();
  }
  function labelAt(t) {
    for (const l of data.labels || []) if (t >= l[0] && t < l[1]) return l[2];
    return "";
  }
  function show(t) {
    clockT = Math.max(0, Math.min(t, duration));
    if (mixer) { action.time = clockT; mixer.update(0); }
    $("scrub").value = String(clockT);
    $("time").textContent = clockT.toFixed(2) + " s";
    $("label").textContent = labelAt(clockT);
    state.animTime = action ? action.time : 0;
    renderer.render(scene, camera);
  }
  function now() {  // the audio clock when there is sound, else the wall clock at the chosen speed
    if (data.audio && !audio.paused) return audio.currentTime + off;
    const w = performance.now() / 1000, dt = w - lastWall;
    lastWall = w;
    return clockT + (playing ? dt * Number($("speed").value) : 0);
  }
  function frame() {
    if (playing) {
      const t = now();
      if (t >= duration) { pause(); show(duration); } else show(t);
      if (data.audio && !audio.paused) state.lag = Math.abs(state.animTime - (audio.currentTime + off));
    }
    requestAnimationFrame(frame);
  }
  function play() {
    if (clockT >= duration) clockT = 0;
    playing = true; lastWall = performance.now() / 1000;
    $("play").textContent = "pause";
    if (data.audio) { audio.currentTime = Math.max(0, clockT - off); audio.playbackRate = Number($("speed").value); audio.play().catch((e) => state.errors.push(String(e))); }
  }
  function pause() {
    playing = false; $("play").textContent = "play";
    if (data.audio) audio.pause();
  }
  $("play").onclick = () => (playing ? pause() : play());
  $("scrub").oninput = () => { const t = Number($("scrub").value); if (data.audio) audio.currentTime = Math.max(0, t - off); show(t); };
  $("speed").onchange = () => { audio.playbackRate = Number($("speed").value); audio.preservesPitch = true; lastWall = performance.now() / 1000; };
  $("sagittal").onclick = () => { setView("sagittal"); show(clockT); };
  $("oblique").onclick = () => { setView("oblique"); show(clockT); };
  window.addEventListener("hashchange", () => fromHash());
  function fromHash() {
    const m = /t=([0-9.]+)/.exec(location.hash);
    if (m) { pause(); if (data.audio) audio.currentTime = Math.max(0, Number(m[1]) - off); show(Number(m[1])); }
  }
  if (data.audio) audio.src = "data:audio/wav;base64," + data.audio;
  const glb = b64bytes(data.glb);
  new GLTFLoader().parse(glb.buffer, "", (gltf) => {
    scene.add(gltf.scene);
    const box = new THREE.Box3();
    gltf.scene.updateMatrixWorld(true);
    gltf.scene.traverse((o) => {
      if (!o.isMesh) return;
      const n = (o.name + " " + (o.parent ? o.parent.name : "")).toLowerCase();
      const m = (o.material = o.material.clone());  // parts share the exporter's default material
      if (n.includes("maxilla")) { m.transparent = true; m.opacity = 0.35; m.depthWrite = false; m.color.set(0xe8e0c8); }
      else if (n.includes("mandible")) { m.transparent = true; m.opacity = 0.45; m.depthWrite = false; m.color.set(0xe8e0c8); }
      else if (n.includes("tongue")) { m.color.set(0xc83a42); }
      else if (n.includes("coil")) { m.color.set(0x2060ff); m.depthTest = false; o.renderOrder = 10; }
      if (/tongue|mandible|maxilla/.test(n)) box.expandByObject(o);
    });
    if (box.isEmpty()) box.setFromObject(gltf.scene);
    centre = box.getCenter(new THREE.Vector3());
    radius = box.getSize(new THREE.Vector3()).length() / 2;
    mixer = new THREE.AnimationMixer(gltf.scene);
    const clip = gltf.animations[0];
    action = mixer.clipAction(clip); action.play(); action.paused = false;
    duration = data.duration || clip.duration;
    $("scrub").max = String(duration); $("scrub").step = String(1 / fps);
    for (const [a, b, text] of data.labels || []) {  // the label tier under the scrubber; a click seeks
      if (b <= 0 || a >= duration) continue;
      const seg = document.createElement("span");
      seg.textContent = text; seg.title = `${text} ${a.toFixed(2)}-${b.toFixed(2)} s`;
      seg.style.left = `${(100 * Math.max(a, 0)) / duration}%`;
      seg.style.width = `${(100 * (Math.min(b, duration) - Math.max(a, 0))) / duration}%`;
      seg.onclick = () => { pause(); if (data.audio) audio.currentTime = Math.max(0, a - off); show(Math.max(a, 0)); };
      $("tier").appendChild(seg);
    }
    setView("sagittal");
    show(0);
    fromHash();
    state.ready = true; state.duration = duration; state.fps = fps;
    state.show = show; state.play = play; state.pause = pause;
    state.pixels = () => { const gl = renderer.getContext(); const px = new Uint8Array(gl.drawingBufferWidth * gl.drawingBufferHeight * 4);
      gl.readPixels(0, 0, gl.drawingBufferWidth, gl.drawingBufferHeight, gl.RGBA, gl.UNSIGNED_BYTE, px); return px; };
    requestAnimationFrame(frame);
    if (location.hash.includes("selftest")) selftest(state);
  }, (err) => { state.errors.push(String(err)); console.error(err); });
}

async function selftest(state) {
  // For the browser test: pictures at two times differ, and while playing the animation time follows the audio.
  const out = { duration: state.duration };
  state.show(0.25 * state.duration); const a = state.pixels();
  state.show(0.75 * state.duration); const b = state.pixels();
  let diff = 0; for (let i = 0; i < a.length; i += 4) if (Math.abs(a[i] - b[i]) > 8) diff++;
  out.changedPixels = diff;
  state.show(0); state.play();
  const lags = [];
  await new Promise((res) => { const t0 = performance.now(); const tick = () => {
    if (state.lag !== undefined) lags.push(state.lag);
    if (performance.now() - t0 < 1200) requestAnimationFrame(tick); else res(); }; requestAnimationFrame(tick); });
  state.pause();
  out.maxLag = lags.length ? Math.max(...lags) : null; out.lagSamples = lags.length;
  out.audioTime = document.getElementById("audio").currentTime;
  out.errors = state.errors.concat(window.emaErrors || []);
  const pre = document.createElement("pre"); pre.id = "selftest"; pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
}
