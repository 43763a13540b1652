"""The parameters of a calibration as one pytree: ports, layers, intrinsics, rig poses and board poses.

`RigParams` describes a rig of C >= 1 cameras that see one target in V synchronised frames:

    RigParams
      cameras: (CameraParams, ...)       one per camera
        port: PortParams | None          the camera's own port, in its frame (None: it looks through the
                                         rig's shared port)
        intrinsics: (4,)                 k_fx, k_fy, k_cx, k_cy relative to the nominal K0
      shared_port: PortParams | None     one interface stack in front of every camera, in the reference
                                         frame (camera 0's), or None when each camera has its own
      cam_from_ref: (C - 1, 6)           (rvec, t) of cameras 1.. : x_cam = R x_ref + t (x_right = R x_left
                                         + t for a stereo pair); camera 0 is the reference
      ref_from_board: (V, 6)             (rvec, tvec) of the board per frame: x_ref = R x_board + tvec

    PortParams (internal coordinates, all O(1) and unconstrained)
      normal_ab: (2,)    n = (a, b, 1) / |(a, b, 1)|: a smooth 2-dof chart around the optical axis, valid for
                         tilts well below 90 degrees
      distance: ()       d [m], used as max(distance, DISTANCE_FLOOR) (see there why not log d)
      log_ratio: ()      log r
      thickness: (L,)    each layer's thickness [m], used as max(thickness, ABSENT_THICKNESS) (the layers'
                         ratios are data, held); in metres, not log, for the reason d is (see there)

A mono calibration is the case C = 1 (`cam_from_ref` has no rows). Free and held parameters are a mask: a
pytree of the same structure with bool leaves (`held_mask`, `with_group`). Named groups address it:
port groups "normal", "distance", "ratio", "thickness<i>" and "intrinsics" of a camera (the port groups of a
camera without its own port address the shared port), and the rig leaves `cam_from_ref`, `ref_from_board`.
The solver sees the flattened tree (`flatten`, leaf order as above), so its columns follow from the structure
and no module writes offsets by hand.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import flatport

# Thickness used for a layer "absent" in a nested test: its effect on the pixels is ~1e-9 of one layer's.
# It is also the floor of the stored thickness, which is in metres like d: paraxially a slab of thickness t
# and index n_g moves the pixels as d (1 - 1/r) + t (1/n_g - 1/r) does, so (d, t) has a nearly flat valley
# wherever the views leave the slab open. That valley is a straight line in (d, t) and a curve in (d, log t):
# in log t LM crawled along it (typical scene, 20 views, one 6 mm slab: 200 steps, MAX_STEPS, in the full
# fit), in metres it takes 14 (benchmarks/calib_speed.py, typical20_slab).
ABSENT_THICKNESS = 1e-9
# d is stored in metres and used clamped: d = max(distance, DISTANCE_FLOOR). In log d the cost flattens as
# d -> 0: when the views' best d is the bound, LM crawled toward it (200 steps, ending at d ~ 1e-14 m), and a
# start that went there never came back. A smooth reflecting chart sqrt(u^2 + floor^2) reaches the bound,
# but slowly (~120 LM steps: the Gauss-Newton model misses the kink). In metres LM steps onto the floor in a
# few steps; there d's Jacobian column is zero and the fit stops. A fit can also land there by mistake (a
# first step with bad poses), so fits that end on the floor are fitted again from above and the lower kept
# (`_start.fit_off_the_floor`). 1 um is no different from 0 for any housing: an
# estimate on the floor is "at the bound d = 0" (`_verdicts`).
DISTANCE_FLOOR = 1e-6
INTRINSICS_NAMES = ("k_fx", "k_fy", "k_cx", "k_cy")


def distance_from_chart(distance):
    """d [m] of the stored entry: max(distance, DISTANCE_FLOOR) (traceable; a float in, a float out)."""
    if isinstance(distance, (float, np.floating)):
        return max(float(distance), DISTANCE_FLOOR)
    return jnp.maximum(distance, DISTANCE_FLOOR)


def distance_chart_slope(distance):
    """d d / d (stored entry) (numpy): 1 above the floor, 0 on it."""
    return 1.0 if float(distance) > DISTANCE_FLOOR else 0.0


def thickness_from_chart(thickness):
    """Thicknesses [m] of the stored entries: max(thickness, ABSENT_THICKNESS) (traceable; numpy in, numpy
    out; a float in, a float out)."""
    if isinstance(thickness, (float, np.floating)):
        return max(float(thickness), ABSENT_THICKNESS)
    if isinstance(thickness, np.ndarray):
        return np.maximum(thickness.astype(np.float64), ABSENT_THICKNESS)
    return jnp.maximum(thickness, ABSENT_THICKNESS)


def thickness_chart_slope(thickness):
    """d thickness / d (stored entry) (numpy): 1 above the floor, 0 on it."""
    return 1.0 if float(thickness) > ABSENT_THICKNESS else 0.0


class PortParams(eqx.Module):
    """A flat port's stack of interfaces in internal coordinates (see the module docstring)."""

    normal_ab: jax.Array
    distance: jax.Array
    log_ratio: jax.Array
    thickness: jax.Array

    @classmethod
    def from_values(cls, normal, distance, ratio, thicknesses=()):
        """From natural values (numpy). normal need not be unit; it must have n_z > 0. Thicknesses below
        `ABSENT_THICKNESS` are raised to it (a layer the start says is absent)."""
        n = np.asarray(normal, np.float64)
        if n[2] <= 0:
            raise ValueError("normal must point forward (n_z > 0): the port is in front of the camera")
        thick = np.maximum(np.asarray(thicknesses, np.float64).reshape(-1), ABSENT_THICKNESS)
        return cls(
            np.array([n[0] / n[2], n[1] / n[2]]),
            np.float64(distance),
            np.log(np.float64(ratio)),
            thick,
        )

    @classmethod
    def from_port(cls, port):
        """From a `flatport.FlatPort` (numpy)."""
        return cls.from_values(
            np.asarray(port.normal), float(port.distance), float(port.ratio), np.asarray(port.thicknesses)
        )

    @property
    def n_layers(self):
        return self.thickness.shape[0]

    def to_port(self, layer_ratios):
        """`flatport.FlatPort` (traceable); layer_ratios (L,) are the slabs' held ratios."""
        a, b = self.normal_ab[0], self.normal_ab[1]
        normal = jnp.stack([a, b, jnp.ones_like(a)])
        thick = thickness_from_chart(self.thickness)
        layers = tuple((thick[i], layer_ratios[i]) for i in range(layer_ratios.shape[0]))
        d = distance_from_chart(self.distance)
        return flatport.FlatPort(normal, d, jnp.exp(self.log_ratio), layers=layers)

    def to_port_numpy(self, layer_ratios):
        """The same `FlatPort` with concrete values computed in numpy (no JAX dispatch for a one-off)."""
        ab = np.asarray(self.normal_ab, np.float64)
        thick = self.thicknesses_numpy()
        return flatport.FlatPort(
            np.array([ab[0], ab[1], 1.0]),
            distance_from_chart(float(self.distance)),
            float(np.exp(self.log_ratio)),
            layers=[(float(t), float(r)) for t, r in zip(thick, layer_ratios, strict=True)],
        )

    def thicknesses_numpy(self):
        """The layers' thicknesses [m] (L,) (numpy): the stored entries on their floor."""
        return thickness_from_chart(np.asarray(self.thickness, np.float64))


class CameraParams(eqx.Module):
    """One camera's parameters: its port (None: the rig's shared port, or its group's) and intrinsics offsets
    (4,). leader (static): for a camera without its own port in a port group, the index of the group's first
    camera, whose port it looks through (the port given in that camera's frame); -1 otherwise."""

    port: PortParams | None
    intrinsics: jax.Array
    leader: int = eqx.field(static=True, default=-1)


class RigParams(eqx.Module):
    """All parameters of a calibration of C cameras over V frames (see the module docstring)."""

    cameras: tuple
    shared_port: PortParams | None
    cam_from_ref: jax.Array
    ref_from_board: jax.Array

    @property
    def n_cameras(self):
        return len(self.cameras)

    def port_of(self, camera):
        """The PortParams that camera `camera` looks through (its own, its group's, or the shared one)."""
        cam = self.cameras[camera]
        if cam.port is None and cam.leader >= 0:
            return self.cameras[cam.leader].port
        return self.shared_port if cam.port is None else cam.port

    def without_board_poses(self):
        """The same tree with an empty (0, 6) `ref_from_board`: the parameters every view shares."""
        return eqx.tree_at(lambda p: p.ref_from_board, self, jnp.zeros((0, 6)))


# ----------------------------------------------------------------------------------------- intrinsics


def intrinsics_K(offsets, K0):
    """K from offsets (4,) relative to K0 (traceable): fx = fx0 (1 + k_fx), cx = cx0 + fx0 k_cx, ..."""
    k = offsets
    fx0, fy0 = K0[0, 0], K0[1, 1]
    return (
        K0.at[0, 0]
        .set(fx0 * (1 + k[0]))
        .at[1, 1]
        .set(fy0 * (1 + k[1]))
        .at[0, 2]
        .set(K0[0, 2] + fx0 * k[2])
        .at[1, 2]
        .set(K0[1, 2] + fy0 * k[3])
    )


def intrinsics_K_numpy(offsets, K0):
    k = np.asarray(offsets, np.float64)
    K = np.array(K0, np.float64)
    fx0, fy0 = K[0, 0], K[1, 1]
    K[0, 0], K[1, 1] = fx0 * (1 + k[0]), fy0 * (1 + k[1])
    K[0, 2], K[1, 2] = K[0, 2] + fx0 * k[2], K[1, 2] + fy0 * k[3]
    return K


def intrinsics_offsets(K, K0):
    """Offsets (4,) of a calibrated K relative to the nominal K0 (inverse of `intrinsics_K_numpy`)."""
    K, K0 = np.asarray(K, np.float64), np.asarray(K0, np.float64)
    return np.array(
        [
            K[0, 0] / K0[0, 0] - 1,
            K[1, 1] / K0[1, 1] - 1,
            (K[0, 2] - K0[0, 2]) / K0[0, 0],
            (K[1, 2] - K0[1, 2]) / K0[1, 1],
        ]
    )


# ------------------------------------------------------------------------------------------- shared port


def port_in_camera(port, rvec_t):
    """A port given in the reference frame, seen from a camera with cam_from_ref (rvec, t) (6,): the plane
    {n . x_ref = d} is {(R n) . x_cam = d + (R n) . t} (traceable)."""
    R = flatport.rotation_from_rvec(rvec_t[:3])
    n = R @ port.normal
    return flatport.FlatPort(n, port.distance + n @ rvec_t[3:], port.ratio, layers=port.layers)


def port_from_leader(port, rig_leader, rig_camera):
    """A group's port given in its leader camera's frame, seen from another camera of the group; rig_*: the
    (6,) cam_from_ref (rvec, t) of each (zeros for the reference camera) (traceable). The plane {n_l . x_l =
    d_l} is {(R_l^T n_l) . x_ref = d_l - n_l . t_l} in the reference frame, then `port_in_camera`."""
    R_l = flatport.rotation_from_rvec(rig_leader[:3])
    in_ref = flatport.FlatPort(
        R_l.T @ port.normal, port.distance - port.normal @ rig_leader[3:], port.ratio, layers=port.layers
    )
    return port_in_camera(in_ref, rig_camera)


def group_port(params, camera, layer_ratios):
    """`FlatPort` (traceable) of a camera that looks through its group's port (`CameraParams.leader`),
    layer_ratios: the group's slabs' ratios."""
    leader = params.cameras[camera].leader
    zero = jnp.zeros(6, params.cam_from_ref.dtype)
    rig = lambda c: zero if c == 0 else params.cam_from_ref[c - 1]  # noqa: E731
    port = params.cameras[leader].port.to_port(layer_ratios)
    return port_from_leader(port, rig(leader), rig(camera))


# ----------------------------------------------------------------------------------------- flattening


def flatten(tree):
    """Leaves of a parameter tree (or mask) concatenated in tree order: the solver's vector (numpy)."""
    leaves = jax.tree_util.tree_leaves(tree)
    return np.concatenate([np.ravel(np.asarray(x)) for x in leaves]) if leaves else np.zeros(0)


def unflatten(like, flat):
    """Inverse of `flatten`: a tree shaped like `like` from a vector (numpy)."""
    leaves, treedef = jax.tree_util.tree_flatten(like)
    out, k = [], 0
    for x in leaves:
        x = np.asarray(x)
        out.append(np.asarray(flat[k : k + x.size]).astype(x.dtype).reshape(x.shape))
        k += x.size
    return jax.tree_util.tree_unflatten(treedef, out)


def column_indices(params):
    """The tree of the columns each entry has in the flattened vector (int arrays shaped like the leaves)."""
    n = flatten(params).size
    leaves, treedef = jax.tree_util.tree_flatten(params)
    out, k = [], 0
    for x in leaves:
        size = np.asarray(x).size
        out.append(np.arange(k, k + size).reshape(np.shape(x)))
        k += size
    assert k == n
    return jax.tree_util.tree_unflatten(treedef, out)


def tree_where(mask, a, b):
    """Leafwise where(mask, a, b) of two parameter trees (traceable)."""
    return jax.tree_util.tree_map(jnp.where, mask, a, b)


def tree_where_numpy(mask, a, b):
    return jax.tree_util.tree_map(lambda m, x, y: np.where(m, x, y), mask, a, b)


def copy_tree(tree):
    return jax.tree_util.tree_map(lambda x: np.array(x, copy=True), tree)


# ------------------------------------------------------------------------------------ groups and masks


def port_group_names(n_layers):
    return ("normal", "distance", "ratio") + tuple(f"thickness{i}" for i in range(n_layers))


def camera_group_names(n_layers):
    """The named groups of one camera with an n_layers port, in parameter order."""
    return port_group_names(n_layers) + ("intrinsics",)


def group_size(group):
    return {"normal": 2, "intrinsics": 4}.get(group, 1)


def _locate(params, group, camera):
    """(where, index) of a group: `where(tree)` is the leaf holding it, index the entries (None: all)."""
    if group == "intrinsics":
        return (lambda p: p.cameras[camera].intrinsics), None
    if group in ("cam_from_ref", "ref_from_board"):
        return (lambda p: getattr(p, group)), None
    own = params.cameras[camera].port is not None
    leader = params.cameras[camera].leader
    if not own and leader >= 0:  # a port group: its leader's port
        own, camera = True, leader

    def port(p):
        return p.cameras[camera].port if own else p.shared_port

    if group == "normal":
        return (lambda p: port(p).normal_ab), None
    if group == "distance":
        return (lambda p: port(p).distance), None
    if group == "ratio":
        return (lambda p: port(p).log_ratio), None
    if group.startswith("thickness") and group[9:].isdigit():
        i = int(group[9:])
        if i < params.port_of(camera).n_layers:
            return (lambda p: port(p).thickness), i
    raise ValueError(
        f"unknown group {group!r}; use normal, distance, ratio, thickness<i>, intrinsics, cam_from_ref or "
        "ref_from_board"
    )


def get_group(tree, group, camera=0):
    """The entries of `group` of `camera` (numpy): an array (or a scalar for one entry of a leaf)."""
    where, i = _locate(tree, group, camera)
    leaf = np.asarray(where(tree))
    return leaf if i is None else leaf[i]


def with_group(tree, group, value, camera=0):
    """A copy of the tree (numpy leaves) with `group` of `camera` set to value (broadcast to its shape)."""
    where, i = _locate(tree, group, camera)
    leaf = np.array(where(tree), copy=True)
    if i is None:
        leaf[...] = value
    else:
        leaf[i] = value
    return eqx.tree_at(where, tree, leaf)


def held_mask(params):
    """The all-held mask of a parameter tree: every leaf False."""
    return jax.tree_util.tree_map(lambda x: np.zeros(np.shape(x), bool), params)


def natural_values(params, camera=0):
    """Natural values of a camera's groups: normal (unit (3,)), distance, ratio, thickness<i> [m] and
    intrinsics (the 4 offsets), as floats and numpy arrays."""
    port = params.port_of(camera)
    v = np.array([*np.asarray(port.normal_ab, np.float64), 1.0])
    out = dict(normal=v / np.linalg.norm(v))
    out["distance"] = distance_from_chart(float(port.distance))
    out["ratio"] = float(np.exp(port.log_ratio))
    for i, t in enumerate(port.thicknesses_numpy()):
        out[f"thickness{i}"] = float(t)
    out["intrinsics"] = np.asarray(params.cameras[camera].intrinsics, np.float64).copy()
    return out


def reported_entries(params, prefix="", camera=0, intrinsics=None):
    """The entries of a camera's port and intrinsics reported in natural units, in parameter order: a list
    of (name, column, d natural / d internal), and the columns of the normal chart (a, b). intrinsics: the
    (camera, prefix) pairs whose intrinsics follow the port's entries (None: this camera's, under `prefix`;
    a rig names each camera's under the camera's name, whatever port it looks through)."""
    cols = column_indices(params)
    port, pcol = params.port_of(camera), cols.port_of(camera)
    entries = [
        (prefix + "normal_a", int(pcol.normal_ab[0]), 1.0),
        (prefix + "normal_b", int(pcol.normal_ab[1]), 1.0),
    ]
    entries.append((prefix + "distance", int(pcol.distance), distance_chart_slope(port.distance)))
    entries.append((prefix + "ratio", int(pcol.log_ratio), float(np.exp(port.log_ratio))))
    for i, (c, t) in enumerate(zip(np.ravel(pcol.thickness), np.asarray(port.thickness), strict=True)):
        entries.append((f"{prefix}thickness{i}", int(c), thickness_chart_slope(t)))
    for cam, pre in ((camera, prefix),) if intrinsics is None else intrinsics:
        for name, c in zip(INTRINSICS_NAMES, np.ravel(cols.cameras[cam].intrinsics), strict=True):
            entries.append((pre + name, int(c), 1.0))
    return entries, (int(pcol.normal_ab[0]), int(pcol.normal_ab[1]))
