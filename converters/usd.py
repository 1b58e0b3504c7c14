"""USD writer (``usd-core``): a UsdSkel character, ``.usda`` (text), ``.usdc`` or ``.usd`` (crate).

What is written
    ``/Character``, a ``SkelRoot`` and the default prim, holding ``Skeleton`` (joints as paths,
    parents before children; ``restTransforms`` the local rest pose, ``bindTransforms`` the world
    bind pose), ``Skeleton/Animation`` (``translations``, ``rotations`` and ``scales`` authored
    together on every frame, bound as the skeleton's ``skel:animationSource``) and the skinned body
    ``Body``: the motion's own mesh, or a capsule body for a skeleton without one
    (:mod:`.capsules`), with per-face-vertex normals and ``st``, and ``primvars:skel:jointIndices``
    and ``jointWeights`` (four influences per vertex, normalised). Stage metadata: ``upAxis``,
    ``metersPerUnit``, ``timeCodesPerSecond`` (the clip's rate; a rate within 0.01 % of a whole
    number is that number), start and end time codes.

Units and axes
    Lengths are meters unless ``stages.export.units`` names another unit (the source's own unit
    is used when it is a common one); ``up_axis = "z"`` writes Z-up with the data turned to match.
    Joint names become valid USD path elements (other characters replaced by ``_``, made unique);
    the original names are kept in ``customData`` of the skeleton (``mocap:jointNames``).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.boundary import Z_UP_TO_Y_UP, change_basis, unit_for_writing, whole_frame_rate
from mocap.pipeline.errors import ConfigError
from mocap.pipeline.formats import Format, Warn, WriteOptions
from mocap.pipeline.kinematics import bind_matrices, transforms
from mocap.pipeline.motion import Motion

from .capsules import capsule_body, rig_radii

__all__ = ["USD", "USDA", "USDC", "write_usd"]

_INSTALL_HINT = "pip install usd-core"


def _pxr():  # type: ignore[no-untyped-def]
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt
    except ImportError:
        raise ConfigError(f"writing USD needs the usd-core package; install it with `{_INSTALL_HINT}`") from None
    return Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt


def _element_names(names: tuple[str, ...]) -> list[str]:
    """Valid, unique USD path elements for joint names."""
    out: list[str] = []
    seen: set[str] = set()
    for name in names:
        element = re.sub(r"[^0-9A-Za-z_]", "_", name) or "joint"
        if element[0].isdigit():
            element = "_" + element
        base, k = element, 1
        while element in seen:
            element, k = f"{base}_{k}", k + 1
        seen.add(element)
        out.append(element)
    return out


def write_usd(motion: Motion, path: Path, options: WriteOptions = WriteOptions(), warn: Warn = lambda _: None) -> list[Path]:
    """Write ``motion`` as a UsdSkel stage at ``path`` (the extension picks text or crate)."""
    Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
    path = Path(path)
    skel = motion.skeleton
    _, meters_per_unit = unit_for_writing(motion.source, options.units, uncommon_fallback="m")
    up_axis = "y" if options.up_axis == "source" else options.up_axis
    scale = 1.0 / meters_per_unit

    mesh = motion.mesh if motion.mesh is not None else capsule_body(skel, rig_radii(skel))
    translations = motion.joint_translations_m()
    local = np.asarray(motion.local_rotations_quat_wxyz)
    rest_local_t = np.array(skel.offsets_m)
    rest_local_q = np.asarray(skel.rest_rotations_quat_wxyz)
    bind = bind_matrices(skel, mesh)
    index_of = {n: i for i, n in enumerate(skel.names)}
    points = mesh.positions_m
    normals = mesh.normals
    if up_axis == "z":
        basis = rot.conjugate(Z_UP_TO_Y_UP)
        turn = rot.to_matrix(basis)
        (translations, rest_local_t, points), (local, rest_local_q) = change_basis(basis, positions=(translations, rest_local_t, points), rotations=(local, rest_local_q))
        normals = None if normals is None else normals @ turn.T
        conjugate = np.eye(4)
        conjugate[:3, :3] = turn
        bind = conjugate @ bind @ conjugate.T
    translations = translations * scale
    rest_local_t = rest_local_t * scale
    points = points * scale
    bind = bind.copy()
    bind[:, :3, 3] *= scale

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up_axis == "z" else UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    fps = float(whole_frame_rate(1 / motion.frame_time_s))
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(motion.num_frames - 1)
    root = UsdSkel.Root.Define(stage, "/Character")
    stage.SetDefaultPrim(root.GetPrim())

    elements = _element_names(skel.names)
    joint_paths: list[str] = []
    for j, element in enumerate(elements):
        parent = skel.parents[j]
        joint_paths.append(element if parent < 0 else f"{joint_paths[parent]}/{element}")
    tokens = Vt.TokenArray(joint_paths)
    skeleton = UsdSkel.Skeleton.Define(stage, "/Character/Skeleton")
    skeleton.CreateJointsAttr(tokens)
    skeleton.CreateJointNamesAttr(Vt.TokenArray(elements))
    skeleton.GetPrim().SetCustomDataByKey("mocap:jointNames", Vt.StringArray(list(skel.names)))

    def matrices(values: np.ndarray) -> object:
        return Vt.Matrix4dArray([Gf.Matrix4d(*m.T.reshape(-1).tolist()) for m in values])

    skeleton.CreateRestTransformsAttr(matrices(transforms(rest_local_t, rest_local_q)))
    skeleton.CreateBindTransformsAttr(matrices(bind))

    animation = UsdSkel.Animation.Define(stage, "/Character/Skeleton/Animation")
    animation.CreateJointsAttr(tokens)
    t_attr = animation.CreateTranslationsAttr()
    r_attr = animation.CreateRotationsAttr()
    s_attr = animation.CreateScalesAttr()
    ones = Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0, 1.0)] * skel.num_joints)
    for f in range(motion.num_frames):
        t_attr.Set(Vt.Vec3fArray.FromNumpy(translations[f].astype(np.float32)), f)
        r_attr.Set(Vt.QuatfArray([Gf.Quatf(float(q[0]), float(q[1]), float(q[2]), float(q[3])) for q in local[f]]), f)
        s_attr.Set(ones, f)
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([animation.GetPath()])

    body = UsdGeom.Mesh.Define(stage, "/Character/Body")
    body.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    body.CreateFaceVertexCountsAttr(Vt.IntArray(mesh.face_sizes.tolist()))
    body.CreateFaceVertexIndicesAttr(Vt.IntArray(mesh.corner_vertices.tolist()))
    body.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    body.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*points.min(axis=0).tolist()), Gf.Vec3f(*points.max(axis=0).tolist())]))
    if normals is not None:
        body.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))
        body.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    if mesh.uvs is not None:
        st = UsdGeom.PrimvarsAPI(body).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        st.Set(Vt.Vec2fArray.FromNumpy(mesh.uvs.astype(np.float32)))
    binding = UsdSkel.BindingAPI.Apply(body.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    indices, weights = mesh.top_influences(np.array([index_of[n] for n in mesh.skin_joints], dtype=np.int64))
    binding.CreateJointIndicesPrimvar(False, 4).Set(Vt.IntArray(indices.reshape(-1).tolist()))
    binding.CreateJointWeightsPrimvar(False, 4).Set(Vt.FloatArray(weights.reshape(-1).tolist()))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    stage.GetRootLayer().Save()
    return [path]


USD = Format(name="usd", extensions=(".usd",), description="USD (UsdSkel) stage, crate (write)", write=write_usd, requires=("pxr", "trimesh"), install_hint=_INSTALL_HINT)
USDA = Format(name="usda", extensions=(".usda",), description="USD (UsdSkel) stage, text (write)", write=write_usd, requires=("pxr", "trimesh"), install_hint=_INSTALL_HINT)
USDC = Format(name="usdc", extensions=(".usdc",), description="USD (UsdSkel) stage, crate (write)", write=write_usd, requires=("pxr", "trimesh"), install_hint=_INSTALL_HINT)
