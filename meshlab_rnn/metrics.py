"""Error metrics: mean angular error (paper Eq 14) and Hausdorff distances (Eq 15-16)."""

from __future__ import annotations

import numpy as np

from .geometry import unit_face_normals
from .validation import MeshValidationError, check_face_vectors, check_mesh, check_vertices

__all__ = [
    "angular_errors",
    "angular_error_summary",
    "angular_summary",
    "normal_angular_errors",
    "mean_angular_error",
    "vertex_hausdorff",
    "surface_hausdorff",
    "shared_faces",
]


def unit_angles(N: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Angle in degrees between corresponding rows of two trusted arrays of unit normals (package-internal kernel).

    No checks and the plain ``arccos`` of the clipped dot product: the inner loops'
    form (the cascade's training record and noise estimate, the gate's features,
    which the shipped models were fitted on, to the bit). To score normals from
    outside, use :func:`normal_angular_errors`, which validates, normalises and is
    accurate near 0 and 180 degrees.
    """
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", N, G), -1.0, 1.0)))


def normal_angular_errors(N, N_ref) -> np.ndarray:
    """Angle in degrees between corresponding unit vectors.

    Parameters
    ----------
    N, N_ref : array_like, shape (m, 3)
        Normals; rows are normalised here, a zero row counts as 90 degrees off.

    Returns
    -------
    numpy.ndarray, shape (m,), float64

    Raises
    ------
    MeshValidationError
        If the shapes differ or values are not finite.
    """
    N_ref = np.asarray(N_ref)
    if N_ref.ndim != 2:
        raise MeshValidationError(f"N_ref must have shape (m, 3), got shape {N_ref.shape}")
    N_ref = check_face_vectors(N_ref, N_ref.shape[0], name="N_ref")
    N = check_face_vectors(N, N_ref.shape[0], name="N")
    na, nb = np.linalg.norm(N, axis=1, keepdims=True), np.linalg.norm(N_ref, axis=1, keepdims=True)
    a = N / np.maximum(na, 1e-300)
    b = N_ref / np.maximum(nb, 1e-300)
    # atan2(|a x b|, a.b) rather than arccos(a.b): exact 0 for equal normals, accurate near 0 and 180
    e = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b)))
    e[(na[:, 0] == 0) | (nb[:, 0] == 0)] = 90.0
    return e


def angular_errors(V, F, V_ref, F_ref=None) -> np.ndarray:
    """Per-face angle in degrees between face normals of two meshes with the same connectivity.

    A face without a normal in the reference (zero area, or a sliver below the
    degeneracy tolerance of :func:`meshlab_rnn.geometry.face_normals`) has no
    ground-truth orientation: its error is undefined and returned as NaN; the
    summaries leave it out and count it (:func:`angular_error_summary`). A face
    with a reference normal but none in ``V`` (the scored mesh collapsed it)
    scores 90 degrees, the mean angle of a direction that carries no information.

    Parameters
    ----------
    V : array_like, shape (n, 3)
        Vertices of the mesh to score.
    F : array_like, shape (m, 3)
    V_ref : array_like, shape (n, 3)
        Vertices of the reference (ground-truth) mesh.
    F_ref : array_like, shape (m, 3), optional
        Reference faces; must equal ``F`` when given.

    Returns
    -------
    numpy.ndarray, shape (m,), float64
        NaN exactly on the faces that are degenerate in the reference.

    Raises
    ------
    MeshValidationError
        If the meshes are invalid or their connectivity differs.
    """
    V, F = check_mesh(V, F)
    V_ref = check_vertices(V_ref, name="V_ref")
    if V_ref.shape != V.shape:
        raise MeshValidationError(f"V_ref has shape {V_ref.shape} but V has shape {V.shape}")
    if F_ref is not None:
        F_ref = np.asarray(F_ref)
        if F_ref.shape != F.shape or not np.array_equal(F_ref, F):
            raise MeshValidationError(f"F_ref (shape {F_ref.shape}) differs from F (shape {F.shape})")
    N_ref, ref_ok = unit_face_normals(V_ref, F)
    e = normal_angular_errors(unit_face_normals(V, F)[0], N_ref)
    e[~ref_ok] = np.nan
    return e


def angular_error_summary(V, F, V_ref, F_ref=None) -> dict:
    """Mean, median and max angular error over the faces that have a reference normal.

    See :func:`angular_errors` for the arguments and the definition on degenerate faces.

    Returns
    -------
    dict
        ``mean``, ``median``, ``max`` (degrees), ``faces`` (faces scored) and
        ``degenerate_faces`` (faces left out: no normal in the reference).

    Raises
    ------
    MeshValidationError
        If the meshes are invalid, their connectivity differs, or no face of the
        reference has a normal.
    """
    return angular_summary(angular_errors(V, F, V_ref, F_ref))


def angular_summary(e: np.ndarray) -> dict:
    """Summary of per-face angular errors ``e`` (m,) in degrees, NaN where a face has no reference normal.

    Returns ``mean``, ``median``, ``max`` over the scored faces, ``faces`` (scored) and
    ``degenerate_faces`` (left out).

    Raises
    ------
    MeshValidationError
        If no face is scored.
    """
    scored = e[np.isfinite(e)]
    if scored.size == 0:
        raise MeshValidationError(f"the reference mesh has no face with a normal (all {e.size} faces are degenerate)")
    return {
        "mean": float(scored.mean()),
        "median": float(np.median(scored)),
        "max": float(scored.max()),
        "faces": int(scored.size),
        "degenerate_faces": int(e.size - scored.size),
    }


def mean_angular_error(V, F, V_ref, F_ref=None) -> float:
    """Mean angular error in degrees (Eq 14) over the faces with a reference normal.

    See :func:`angular_errors` for the arguments and the definition on
    degenerate faces; :func:`angular_error_summary` also says how many were left out.

    Raises
    ------
    MeshValidationError
        If the meshes are invalid, their connectivity differs, or no face of the
        reference has a normal.
    """
    return angular_error_summary(V, F, V_ref, F_ref)["mean"]


def vertex_hausdorff(V, V_ref) -> float:
    """Symmetric vertex-to-vertex Hausdorff distance (Eq 15-16).

    Parameters
    ----------
    V : array_like, shape (n, 3)
    V_ref : array_like, shape (k, 3)

    Returns
    -------
    float

    Raises
    ------
    MeshValidationError
        If either point set is invalid.
    """
    V = check_vertices(V, name="V")
    V_ref = check_vertices(V_ref, name="V_ref")
    from scipy.spatial import cKDTree  # here: scipy.spatial costs every import ~0.3 s

    d1 = cKDTree(V_ref).query(V)[0].max()
    d2 = cKDTree(V).query(V_ref)[0].max()
    return float(max(d1, d2))


def _referenced(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh without its unreferenced vertices (new arrays; faces renumbered)."""
    used, F_new = np.unique(F, return_inverse=True)
    if used.size == V.shape[0]:
        return V, F
    return V[used], F_new.reshape(F.shape).astype(np.int64)


def surface_hausdorff(V, F, V_ref, F_ref, *, samples: int | None = None) -> float:
    """Symmetric surface-sampled Hausdorff distance with PyMeshLab's ``get_hausdorff_distance``.

    Each mesh is sampled (vertices and faces) and the distance to the other
    surface measured, in both directions; the larger maximum is returned.
    Unreferenced vertices are not part of a surface and are left out (PyMeshLab
    would sample them as points, so a scan with stray points against itself
    would not give 0). A distance under the single-precision rounding of
    PyMeshLab's samples (``4 x float32 eps``, 4.8e-7, times the largest
    coordinate magnitude) is returned as 0.

    Parameters
    ----------
    V, F : array_like
        The mesh to score.
    V_ref, F_ref : array_like
        The reference mesh.
    samples : int, optional
        Surface samples per direction; default ``max(10 * n_vertices, 10000)``.

    Returns
    -------
    float

    Raises
    ------
    MeshValidationError
        If either mesh is invalid.
    """
    import pymeshlab

    from .io import meshset_from_arrays

    V, F = _referenced(*check_mesh(V, F))
    V_ref, F_ref = _referenced(*check_mesh(V_ref, F_ref, v_name="V_ref", f_name="F_ref"))
    ms = meshset_from_arrays((V, F), (V_ref, F_ref))
    diag = float(np.linalg.norm(np.ptp(np.vstack([V, V_ref]), axis=0)))
    # maxdist defaults to 50% of the bbox diagonal and silently drops farther samples.
    maxdist = pymeshlab.PureValue(2.0 * diag + 1e-12)
    out = []
    for a, b, n in ((0, 1, V.shape[0]), (1, 0, V_ref.shape[0])):
        k = samples if samples is not None else max(10 * n, 10000)
        r = ms.get_hausdorff_distance(
            sampledmesh=a, targetmesh=b, samplevert=True, sampleface=True, samplenum=int(k), maxdist=maxdist
        )
        out.append(r["max"])
    h = float(max(out))
    # PyMeshLab's samples carry single-precision rounding (about 1e-7 x the coordinates'
    # magnitude, seen up to 0.5 of that): below 4 of it there is no distance, a mesh against itself is 0.
    scale = float(np.abs(np.vstack([V, V_ref])).max())
    return 0.0 if h <= max(1e-12 * diag, 4.0 * np.finfo(np.float32).eps * scale) else h


def _edge_keys(F: np.ndarray, n: int) -> np.ndarray:
    """Undirected edge keys ``min * n + max`` of each face's three edges, shape (m, 3)."""
    a, b = F, np.roll(F, -1, axis=1)
    return np.minimum(a, b) * n + np.maximum(a, b)


def _polygons(F: np.ndarray, n: int, diagonals: np.ndarray) -> list[tuple] | None:
    """The polygons (sorted vertex tuples) that the triangles of ``F`` make when merged across ``diagonals``.

    None when a merged group is no polygon: a triangulated polygon of ``t`` triangles has
    ``t + 2`` vertices (no vertex inside). Two unrelated triangulations of one closed
    surface differ in nearly every edge, and merged across them it is one group of all
    the vertices on both sides, which must not count as the same polygons.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = F.shape[0]
    keys = _edge_keys(F, n).ravel()
    face = np.repeat(np.arange(m), 3)
    inner = np.isin(keys, diagonals)
    order = np.argsort(keys[inner], kind="stable")
    k, f = keys[inner][order], face[inner][order]
    pair = np.flatnonzero(k[1:] == k[:-1])  # an inner edge joins the two triangles that share it
    graph = coo_matrix((np.ones(pair.size), (f[pair], f[pair + 1])), shape=(m, m))
    _, label = connected_components(graph, directed=False)
    cv = np.unique(np.c_[np.repeat(label, 3), F.ravel()], axis=0)
    if not np.array_equal(np.bincount(cv[:, 0]), np.bincount(label) + 2):
        return None
    cuts = np.flatnonzero(np.diff(cv[:, 0])) + 1
    return sorted(tuple(part.tolist()) for part in np.split(cv[:, 1], cuts))


def shared_faces(F, F_ref, n_vertices: int) -> np.ndarray | None:
    """Faces on which two meshes of the same vertices can be compared face by face, or None.

    ``F`` itself when it equals ``F_ref``; ``F_ref`` when both triangulate the same
    polygons in another way or order. PyMeshLab writes a quad (any polygon) from
    another starting vertex than the file it read, so the same quad mesh reads
    back with the other diagonal: its polygons are the same and its vertices
    correspond, so the angular error is measured on the reference's triangles.

    Parameters
    ----------
    F, F_ref : array_like, shape (m, 3), int
        Triangles of the scored mesh and of the reference, over the same ``n_vertices`` vertices.
    n_vertices : int

    Returns
    -------
    numpy.ndarray or None
        The faces to score both meshes on, or None when the polygons differ.
    """
    F, F_ref = np.asarray(F, dtype=np.int64), np.asarray(F_ref, dtype=np.int64)
    if F.shape != F_ref.shape or F.ndim != 2 or F.shape[1] != 3:
        return None
    if np.array_equal(F, F_ref):
        return F
    if F.size == 0 or F.min() < 0 or F_ref.min() < 0 or max(F.max(), F_ref.max()) >= n_vertices:
        return None
    n = int(n_vertices)
    ea, eb = np.unique(_edge_keys(F, n)), np.unique(_edge_keys(F_ref, n))
    pa = _polygons(F, n, np.setdiff1d(ea, eb))
    if pa is None or pa != _polygons(F_ref, n, np.setdiff1d(eb, ea)):
        return None
    return F_ref
