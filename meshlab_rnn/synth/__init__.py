"""Training-data synthesis (the ``train`` extra; inference never imports it, ``tests/test_startup.py``).

- :mod:`.primitives`: plain-numpy meshes with known answers (icosphere, box, plane grid) and checks;
- :mod:`.shapes`: procedural CAD-like solids (manifold3d CSG) and organic blobs;
- :mod:`.cad_parts`: mechanical parts from OpenCascade (build123d) and mixed objects;
- :mod:`.depth_scan`: virtual depth scans (trimesh + Embree);
- :mod:`.splits`: the validation splits, disjoint from what the specialists and the gate train on;
- ``_common``: the generators' shared helpers (package-internal).
"""
