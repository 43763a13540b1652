"""refine_intrinsics behind a shared port (issue 25 point 4): each camera's own intrinsics, over noise seeds.

Scene: AquaCal's minimal scenario (data_synth.multicam.aquacal_minimal_scene(42): 2 cameras above one water
surface, 10 ChArUco frames, 0.3 px), fitted as two cameras behind one port, `ports={"wall": (cam0, cam1)}`, with
every camera's in-air fx 1 % high and cx 5 px right of the truth (`perturbed_in_air`). `REFINE` frees cam0's
fx and cx and all four of cam1's. Per noise seed: each camera's fx and cx error against the truth [px], in units
of its reported sigma too, and the fit's cost against the same model's cost at the truth (`truth_ssr`).
tests/test_calib_rig_intrinsics.py runs seed 42 (AquaCal's own draw); RIG_INTRINSICS_FX_PX in
tests/tolerances.py comes from this sweep.

    python -m benchmarks.rig_intrinsics_bench [n_seeds]
"""

import sys
import time

import numpy as np

FX_REL, CX_PX = 0.01, 5.0  # the in-air error put in: fx 1 % high, cx 5 px right
REFINE = {"cam0": ("fx", "cx"), "cam1": True}


def perturbed_in_air(scene):
    """{name: (K, dist)}: the scene's in-air intrinsics with fx * (1 + FX_REL) and cx + CX_PX."""
    out = {}
    for n, (K, dist) in scene.in_air.items():
        K = np.array(K, np.float64)
        K[0, 0] *= 1 + FX_REL
        K[0, 2] += CX_PX
        out[n] = (K, np.asarray(dist))
    return out


def fit(scene):
    """calibrate_rig of the scene as two cameras behind one port, in-air intrinsics perturbed, REFINE free."""
    from flatport import calib

    ports = {"wall": tuple(scene.in_air)}
    return calib.calibrate_rig(
        perturbed_in_air(scene), scene.frames, ports=ports, ratio=1.333, refine_intrinsics=REFINE
    )


def truth_ssr(scene):
    """SSR [px^2] of the true rig (true ports, poses and intrinsics) under the fit's model, weights 1 (every
    corner a camera saw)."""
    import flatport
    from flatport.calib._params import PortParams, intrinsics_offsets
    from flatport.calib._rig_fit import raw_residual_norms
    from flatport.calib._rig_input import RigProblem, check_rig_inputs

    in_air = perturbed_in_air(scene)
    prob = RigProblem(check_rig_inputs(in_air, scene.frames, (), False, {"wall": tuple(in_air)}))
    names = prob.inputs.names
    port = PortParams.from_port(scene.cameras[names[0]].port)  # the reference camera's: the shared plane
    rv = flatport.rvecs_from_rotations(np.stack([scene.cam_from_ref[n][0] for n in names[1:]]))
    rig = [np.concatenate([r, scene.cam_from_ref[n][1]]) for r, n in zip(rv, names[1:], strict=True)]
    intr = [intrinsics_offsets(np.asarray(scene.cameras[n].K), in_air[n][0]) for n in names]
    poses = [np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in scene.ref_from_board]
    # the solver's program with nothing free (`raw_residual_norms`): the fit's compiled program, no other
    norms = raw_residual_norms(prob, prob.params([port], poses, rig, intr))
    return float(np.sum(norms**2))


def fit_ssr(res):
    n = sum(int(m.sum()) for ms in res.inliers.values() for m in ms if m is not None)
    return res.rms**2 * n


def errors(scene, res):
    """{camera: (fx error [px], its sigma [px], cx error [px], its sigma [px])} against the truth."""
    out = {}
    for n in scene.in_air:
        K, K_true = np.asarray(res.cameras[n].K), np.asarray(scene.cameras[n].K)
        K0 = perturbed_in_air(scene)[n][0]
        out[n] = (
            float(K[0, 0] - K_true[0, 0]),
            float(res.std[f"{n}_k_fx"] * K0[0, 0]),
            float(K[0, 2] - K_true[0, 2]),
            float(res.std[f"{n}_k_cx"] * K0[0, 0]),
        )
    return out


def sweep(seeds):
    from flatport.data_synth.multicam import aquacal_minimal_scene

    rows = []
    for s in seeds:
        scene = aquacal_minimal_scene(42, noise_seed=s)
        t = time.process_time()
        res = fit(scene)
        cpu = time.process_time() - t
        e = errors(scene, res)
        rows.append((s, e, fit_ssr(res), truth_ssr(scene), cpu, res.determined))
        cells = "  ".join(
            f"{n}: fx {fx:+.2f} px ({fx / sfx:+.2f} sd), cx {cx:+.2f} px ({cx / scx:+.2f} sd)"
            for n, (fx, sfx, cx, scx) in e.items()
        )
        print(
            f"seed {s}: {cells}  cost fit/truth {rows[-1][2] / rows[-1][3]:.4f}  {cpu:.1f} CPU s", flush=True
        )
    worst = max(abs(e[n][0]) for _, e, *_ in rows for n in e)
    worst_sd = max(abs(e[n][0] / e[n][1]) for _, e, *_ in rows for n in e)
    print(f"largest |fx error|: {worst:.2f} px ({worst_sd:.2f} sd) over seeds {list(seeds)}")
    print(f"largest cost fit/truth: {max(r[2] / r[3] for r in rows):.6f}")
    return rows


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    sweep([42, *range(n - 1)])
