"""From a recording to a Blender rig, in layers that are also dependency boundaries.

Each sub-package may import the ones before it (and :mod:`ema_rig.ema_bvh`), never one after:

* :mod:`.geometry` — numpy only: midline, bones, weights, hinge, built-in anatomy, roles;
* :mod:`.mesh` — mesh files and scans (trimesh, scipy, pymeshlab inside functions);
* :mod:`.plan` — the rig's settings and its design, computed without Blender;
* :mod:`.outputs` — bpy-free writers and metrics (evaluation, glTF, strip, web page);
* :mod:`.blender` — the only code that imports ``bpy``;
* :mod:`.cli` — the ``ema-rig`` command, the demo, the headless batch script, the extension build.

``tests/test_layers.py`` derives these rules from the folders.  ``docs/architecture.md``
draws the data flow.
"""
