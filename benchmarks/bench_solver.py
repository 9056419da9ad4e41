"""AG500 position solver throughput and accuracy versus per-sample scipy.optimize.least_squares.

    python benchmarks/bench_solver.py [--frames 1000] [--scipy-frames 100] [--noise 1e-3]

Workload: the synthetic speaker (10 coils) plus two extra tongue coils 8 mm to
either side of T1 and T3 = 12 coils, ``--frames`` frames at 200 Hz, moved into
the AG500 volume (bounding box centred at the origin, Carstens axes), amplitudes
from the TAPADM model, noise-free and with Gaussian amplitude noise.
Ours: :func:`solve_amplitudes` (best of 3; wall time, and the process CPU time,
which other jobs on a shared machine do not inflate).  Reference: every sample solved on
its own by ``scipy.optimize.least_squares`` (method "lm", analytic Jacobian,
x = x, y, z, phi, theta), started from the previous sample's result like TAPADM
(the first frame from the true pose, which favours scipy), on the first
``--scipy-frames`` frames and extrapolated.  Targets: >= 50,000 coil-samples/s on
2 cores, >= 30x faster than the reference.  Prints a table; asserts nothing.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ema_rig.ema_bvh.ag500_model import forward_amplitudes, forward_jacobian
from ema_rig.ema_bvh.axes import CARSTENS_TO_CANONICAL, axis_to_phi_theta, phi_theta_to_axis, to_canonical
from ema_rig.ema_bvh.solver import solve_amplitudes
from ema_rig.ema_bvh.synth import synthetic_recording

BACK = CARSTENS_TO_CANONICAL.T


def workload(n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions (F, 12, 3) mm and unit axes in Carstens axes, inside the AG500 volume."""
    rec = synthetic_recording(duration_s=n_frames / 200.0, sample_rate=200.0)
    p = to_canonical(rec.positions, BACK)[:n_frames]
    o = to_canonical(rec.orientations, BACK)[:n_frames]
    side = np.array([0.0, 8.0, 0.0])  # Carstens y is lateral
    p = np.concatenate([p, p[:, [0]] + side, p[:, [2]] - side], axis=1)
    o = np.concatenate([o, o[:, [0]], o[:, [2]]], axis=1)
    lo, hi = p.min(axis=(0, 1)), p.max(axis=(0, 1))
    return p - (lo + hi) / 2, o


def errors(pos: np.ndarray, ax: np.ndarray, p: np.ndarray, o: np.ndarray) -> tuple[float, float, float, float]:
    """(valid fraction, RMS mm, max mm, max degrees) over the samples solved."""
    dp = np.linalg.norm(pos - p, axis=-1)
    da = np.degrees(np.arccos(np.clip(np.sum(ax * o, axis=-1), -1.0, 1.0)))
    ok = np.isfinite(dp)
    return float(ok.mean()), float(np.sqrt(np.mean(dp[ok] ** 2))), float(dp[ok].max()), float(da[ok].max())


def ours(amps: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    best_wall = best_cpu = np.inf
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        rec = solve_amplitudes(amps)
        best_wall, best_cpu = min(best_wall, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu, to_canonical(rec.positions, BACK), to_canonical(rec.orientations, BACK)


def reference(amps: np.ndarray, p: np.ndarray, o: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Per-sample scipy least_squares in time order, each coil from its predecessor."""
    from scipy.optimize import least_squares

    n_frames, n_coils, _ = amps.shape
    pos, ax = np.full((n_frames, n_coils, 3), np.nan), np.full((n_frames, n_coils, 3), np.nan)

    def fun(x, a):
        return forward_amplitudes(x[:3], phi_theta_to_axis(x[3], x[4])) - a

    def jac(x, a):
        return forward_jacobian(x[:3], phi_theta_to_axis(x[3], x[4]))[1]

    t0 = time.perf_counter()
    for c in range(n_coils):
        phi, theta = axis_to_phi_theta(o[0, c])
        x = np.r_[p[0, c], phi, theta]
        for f in range(n_frames):
            res = least_squares(fun, x, jac=jac, method="lm", args=(amps[f, c],))
            if res.success:
                x = res.x
                pos[f, c], ax[f, c] = x[:3], phi_theta_to_axis(x[3], x[4])
    return time.perf_counter() - t0, pos, ax


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--scipy-frames", type=int, default=100)
    ap.add_argument("--noise", type=float, default=1e-3, help="amplitude noise std (amplitude 1 = T1 at the centre)")
    args = ap.parse_args()

    p, o = workload(args.frames)
    clean = forward_amplitudes(p, o)
    n = clean.shape[0] * clean.shape[1]
    sub = slice(0, min(args.scipy_frames, args.frames))
    n_sub = clean[sub].shape[0] * clean.shape[1]
    rows = []
    for label, noise in (("noise-free", 0.0), (f"noise {args.noise:g}", args.noise)):
        amps = clean + np.random.default_rng(0).normal(scale=noise, size=clean.shape)
        wall, cpu, pos, ax = ours(amps)
        t_ref, rpos, rax = reference(amps[sub], p[sub], o[sub])
        ref_full = t_ref / n_sub * n
        rows.append((label, "solve_amplitudes", n, wall, cpu, n / wall, errors(pos, ax, p, o),
                     f"{n / cpu:.0f}/s of CPU time"))
        rows.append((label, "  same, scipy frames", n_sub, np.nan, np.nan, np.nan,
                     errors(pos[sub], ax[sub], p[sub], o[sub]), ""))
        rows.append((label, "scipy least_squares", n_sub, ref_full, np.nan, n_sub / t_ref,
                     errors(rpos, rax, p[sub], o[sub]), f"{ref_full / wall:.0f}x slower"))

    print(f"AG500 solver: {clean.shape[1]} coils x {clean.shape[0]} frames = {n} coil-samples "
          f"(scipy on {n_sub}, time extrapolated to {n})")
    head = (f"{'data':<12} {'method':<20} {'samples':>8} {'wall s':>8} {'cpu s':>7} {'samples/s':>10} "
            f"{'valid':>6} {'rms mm':>8} {'max mm':>8} {'max deg':>8}  ratio")
    print(head)
    print("-" * len(head))
    for label, method, count, wall, cpu, rate, (valid, rms, mx, mxd), note in rows:
        print(f"{label:<12} {method:<20} {count:>8} {wall:>8.3f} {cpu:>7.3f} {rate:>10.0f} "
              f"{valid:>6.3f} {rms:>8.4f} {mx:>8.4f} {mxd:>8.4f}  {note}")


if __name__ == "__main__":
    main()
