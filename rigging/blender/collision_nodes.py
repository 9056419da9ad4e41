"""The palate collision as one Geometry Nodes modifier: the two Shrinkwrap stages, only where a vertex can be inside.

:func:`collision_tree` builds the node group that :func:`.collision.add_collision`
puts after the tongue's Armature modifier (method ``"project"``, the default).
It computes what the two PROJECT Shrinkwraps of method ``"shrinkwrap"`` compute,
stage for stage (Blender's ``shrinkwrap_calc_normal_projection`` with
``wrap_mode='OUTSIDE'``, front faces culled), one Set Position a stage:

1. each vertex of ``EMA collision facing`` casts a ray back along its normal;
   when the nearest hit within ``limit`` is a back face (the ray leaves the
   maxilla), the vertex goes ``offset`` beyond it along the ray;
2. on that result, normals again, each vertex of ``EMA collision`` (within
   reach of the maxilla at the bind pose; the tree leaves the others out by
   their endless first safe ball) casts along its normal and against it; the
   negative hit counts when it is a back face nearer than a valid positive hit
   (Blender casts it with that bound).

A culled first hit means no move, as in Blender (the ray is not continued);
casting only ``limit`` far is the same as Blender's cast-then-reject.

What makes it cheaper than the Shrinkwraps is a filter they cannot have: *safe
balls*.  A vertex ``r`` from the maxilla surface in some pose cannot be inside
the maxilla while it is nearer than ``r`` to where it was then, so only vertices
outside every one of their balls cast rays.  Each vertex has one ball at its
rest position and one at each of a few poses of the recording (point attributes
``ema_collision_ball<k>`` / ``ema_collision_radius<k>``; radii less a margin,
so a vertex stage 1 moves, ``offset`` from the surface, stays selected for
stage 2).  The balls are a bound, not a bake: they hold for any motion, the
recording's poses only make them tight.  An outside vertex's first hit on a
closed maxilla is a front face, so they drop no move there; on an open mesh
(ArtiSynth's, cut at the top) the margin covers what the side test leaves.
Only the selection is evaluated on every vertex (attribute reads and a
distance per ball); the rays sit in the position field, which Set Position
evaluates on the selected vertices alone.

Rays are cast in the maxilla's space (``Object Info`` in *Original* space: its
evaluated mesh and cached BVH tree as they are, not copied and transformed each
frame); when the tongue and the maxilla share a transform (as the rig builds
them) no transform nodes are added.  Nothing runs in Python at playback; the
node types used exist in Blender 4.2 to 5.0.
"""

from __future__ import annotations

import bpy

from ...ema_bvh.errors import SettingsError

__all__ = ["PREFIX", "ball_attribute", "collision_tree", "radius_attribute"]

#: Every point attribute of the collision starts with this.
PREFIX = "ema_collision_"


class _Tree:
    """A little builder: nodes by type and properties, links from (node, output) pairs."""

    def __init__(self, name: str) -> None:
        self.ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
        self.ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
        self.ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
        self.x = 0

    def node(self, kind: str, inputs: dict | None = None, **props) -> bpy.types.Node:
        n = self.ng.nodes.new(kind)
        for k, v in props.items():
            setattr(n, k, v)
        n.location = (self.x, 0)
        self.x += 40
        for key, value in (inputs or {}).items():
            sock = n.inputs[key]
            if isinstance(value, tuple) and isinstance(value[0], bpy.types.Node):
                self.ng.links.new(value[0].outputs[value[1]], sock)
            elif isinstance(value, bpy.types.NodeSocket):
                self.ng.links.new(value, sock)
            else:
                sock.default_value = value
        return n

    def vec(self, op: str, a, b=None, scale=None) -> bpy.types.NodeSocket:
        inputs = {0: a}
        if b is not None:
            inputs[1] = b
        if scale is not None:
            inputs["Scale"] = scale
        n = self.node("ShaderNodeVectorMath", inputs, operation=op)
        return n.outputs["Value" if op in ("DOT_PRODUCT", "LENGTH", "DISTANCE") else "Vector"]

    def math(self, op: str, a, b) -> bpy.types.NodeSocket:
        return self.node("ShaderNodeMath", {0: a, 1: b}, operation=op).outputs[0]

    def logic(self, op: str, a, b=None) -> bpy.types.NodeSocket:
        return self.node("FunctionNodeBooleanMath", {0: a} if b is None else {0: a, 1: b}, operation=op).outputs[0]

    def greater(self, a, b, equal: bool = False) -> bpy.types.NodeSocket:
        n = self.node("FunctionNodeCompare", {0: a, 1: b}, data_type="FLOAT",
                      operation="GREATER_EQUAL" if equal else "GREATER_THAN")
        return n.outputs["Result"]

    def attribute(self, name: str, data_type: str) -> bpy.types.NodeSocket:
        return self.node("GeometryNodeInputNamedAttribute", {"Name": name}, data_type=data_type).outputs["Attribute"]

    def switch(self, kind: str, cond, false, true) -> bpy.types.NodeSocket:
        return self.node("GeometryNodeSwitch", {"Switch": cond, "False": false, "True": true},
                         input_type=kind).outputs["Output"]


def _cast(t: _Tree, target, origin, direction, limit: float):
    """(valid, hit position, distance) of a ray whose nearest hit within ``limit`` is a back face (front ones culled)."""
    ray = t.node("GeometryNodeRaycast", {"Target Geometry": target, "Source Position": origin,
                                         "Ray Direction": direction, "Ray Length": limit})
    back = t.greater(t.vec("DOT_PRODUCT", direction, ray.outputs["Hit Normal"]), 0.0)
    return t.logic("AND", ray.outputs["Is Hit"], back), ray.outputs["Hit Position"], ray.outputs["Hit Distance"]


def ball_attribute(k: int) -> str:
    """Name of the point attribute with the centres of the ``k``-th safe balls (0: the rest positions)."""
    return f"{PREFIX}ball{k}"


def radius_attribute(k: int) -> str:
    """Name of the point attribute with the radii of the ``k``-th safe balls."""
    return f"{PREFIX}radius{k}"


def collision_tree(name: str, maxilla: bpy.types.Object, *, facing_group: str, offset: float, limit: float,
                   balls: int, same_space: bool = False) -> bpy.types.NodeTree:
    """The node group of the two-stage collision against ``maxilla`` (``offset``, ``limit`` in the tongue's units).

    ``balls``: how many safe balls per vertex the point attributes hold (at least 1).  ``same_space``: the
    tongue's and the maxilla's object transforms are taken to be equal (no transform nodes).
    """
    if balls < 1:
        raise SettingsError(f"need at least one safe ball, got {balls}")
    t = _Tree(name)
    try:
        _stages(t, maxilla, facing_group, offset, limit, balls, same_space)
    except BaseException:  # a half-built group is not left behind
        bpy.data.node_groups.remove(t.ng)
        raise
    return t.ng


def _stages(t: _Tree, maxilla: bpy.types.Object, facing_group: str, offset: float, limit: float, balls: int,
            same_space: bool) -> None:
    """Fill ``t`` with the selection and the two stages (see :func:`collision_tree`)."""
    info = t.node("GeometryNodeObjectInfo", {"Object": maxilla}, transform_space="ORIGINAL")
    target = info.outputs["Geometry"]
    # selection (evaluated on every vertex, so only cheap fields): outside all its safe balls (a vertex outside
    # the near group has an endless first one); in each stage's context (a vertex stage 1 moves stays outside
    # them: it ends ``offset`` from the surface, less than the margin taken off every radius)
    here = t.node("GeometryNodeInputPosition").outputs["Position"]
    may = None
    for k in range(balls):
        out = t.greater(t.vec("DISTANCE", here, t.attribute(ball_attribute(k), "FLOAT_VECTOR")),
                        t.attribute(radius_attribute(k), "FLOAT"), equal=True)
        may = out if may is None else t.logic("AND", may, out)
    to_max = from_max = None
    q = here
    if not same_space:  # the matrices once, for both stages
        own = t.node("GeometryNodeObjectInfo", {"Object": (t.node("GeometryNodeSelfObject"), "Self Object")},
                     transform_space="ORIGINAL")
        to_max = t.node("FunctionNodeMatrixMultiply", {
            0: (t.node("FunctionNodeInvertMatrix", {"Matrix": (info, "Transform")}), "Matrix"), 1: (own, "Transform")})
        from_max = t.node("FunctionNodeMatrixMultiply", {
            0: (t.node("FunctionNodeInvertMatrix", {"Matrix": (own, "Transform")}), "Matrix"), 1: (info, "Transform")})
        q = t.node("FunctionNodeTransformPoint", {"Vector": here, "Transform": (to_max, "Matrix")}).outputs[0]
    facing = t.logic("AND", may, t.greater(t.attribute(facing_group, "FLOAT"), 0.5))
    # the normal is a field: each stage evaluates it on its own input (stage 2: on stage 1's result, normals
    # again, as the second Shrinkwrap computes them)
    d = t.node("GeometryNodeInputNormal").outputs["Normal"]
    if to_max is not None:
        d = t.vec("NORMALIZE", t.node("FunctionNodeTransformDirection", {
            "Direction": d, "Transform": (to_max, "Matrix")}).outputs[0])
    out = (t.node("NodeGroupInput"), "Geometry")
    for both in (False, True):  # stage 1, then stage 2 on its result
        # stage 2 takes every near vertex outside its balls: the near group is ball 0's endless radius
        out = _set_moved(t, out, may if both else facing, q, d, here, target, both, offset, limit, from_max)
    t.ng.links.new(out, t.node("NodeGroupOutput").inputs["Geometry"])


def _set_moved(t: _Tree, geometry, selection, q, d, here, target, both: bool, offset: float, limit: float,
               from_max):
    """Set Position of the selected vertices to where one stage puts them (rays evaluated on those alone).

    Stage 1 (not ``both``): the exit back along the normal; stage 2: the nearer exit of the two directions
    (the negative hit counts when nearer than a valid positive one, as Blender casts it with that bound).
    """
    back = t.vec("SCALE", d, scale=-1.0)
    ok, hit, _dist = _cast(t, target, q, back, limit)
    moved = t.vec("ADD", hit, t.vec("SCALE", back, scale=offset))
    if both:
        ok_p, hit_p, dist_p = _cast(t, target, q, d, limit)
        use_n = t.logic("AND", ok, t.logic("OR", t.logic("NOT", ok_p), t.greater(dist_p, _dist)))
        moved = t.switch("VECTOR", use_n, t.vec("ADD", hit_p, t.vec("SCALE", d, scale=offset)), moved)
        ok = t.logic("OR", ok_p, use_n)
    if from_max is not None:
        moved = t.node("FunctionNodeTransformPoint", {"Vector": moved, "Transform": (from_max, "Matrix")}).outputs[0]
    position = t.switch("VECTOR", ok, here, moved)
    return t.node("GeometryNodeSetPosition", {"Geometry": geometry, "Selection": selection,
                                              "Position": position}).outputs["Geometry"]
