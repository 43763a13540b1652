"""A lab's four-camera tank rig (issue 25): `data_synth.lab_rig_scene`, fitted with port groups, against the
Cramér–Rao bound at the truth.

Per seed: one fit with ports={"wall_a": (cam1, cam2), "wall_b": (cam3, cam4)}, r = 1.333 and the 6 mm glass
held; its cost against the same model's at the truth (`cost_over_truth` <= 1: no worse basin); per port and
group the fit determined (verdict "determined"), the error against the truth and the CRB sigma at the truth
(the groups the fit kept free, each camera's own noise level pooled as the fit's sigma); the groups: the
distance d [mm] and the normal's chart n ~ (a, b, 1) (normal_a, normal_b), each port's in its first camera's
frame. The summary: RMSE / CRB over the seeds where the group was determined, against the issue's bar 1.25.
Each seed's row also goes to stderr as it ends (a JSON line), so a long run shows its progress.
"""

import json
import os
import sys
import time

import numpy as np

SEEDS = 50
QUICK_SEEDS = 5


def _truth_ssr(scene):
    import flatport
    from flatport.calib._params import PortParams
    from flatport.calib._rig_input import RigProblem, check_rig_inputs
    from flatport.data_synth.lab_rig import GLASS

    inputs = check_rig_inputs(scene.in_air, scene.frames, [GLASS], False, scene.ports)
    prob = RigProblem(inputs)
    names = inputs.names
    pl = [PortParams.from_port(scene.cameras[names[m[0]]].port) for m in inputs.port_members]
    rv = flatport.rvecs_from_rotations(np.stack([scene.cam_from_ref[n][0] for n in names[1:]]))
    rig = [np.concatenate([r, scene.cam_from_ref[n][1]]) for r, n in zip(rv, names[1:], strict=True)]
    r = prob.residuals(prob.params(pl, [np.concatenate(p) for p in scene.ref_from_board], rig))
    return float(r @ r)


def _values(port):
    """{group: value} of a `FlatPort` in the names of `RigResult.std` (unprefixed): d [m] and the normal's
    chart n ~ (a, b, 1)."""
    n = np.asarray(port.normal, np.float64)
    return {"distance": float(port.distance), "normal_a": n[0] / n[2], "normal_b": n[1] / n[2]}


def _seeds(quick):
    """The seeds: QUICK_SEEDS with --quick, else SEEDS; LAB_RIG_SEEDS (environment) "N" runs the first N,
    "A:B" seeds A to B - 1 (a loaded machine runs the sweep in parts; the summary rows say how many ran)."""
    env = os.environ.get("LAB_RIG_SEEDS")
    if not env:
        return range(QUICK_SEEDS if quick else SEEDS)
    a, _, b = env.partition(":")
    return range(int(a), int(b)) if b else range(int(a))


def run_lab_rig_bench(out_dir=None, quick=False):
    from flatport import calib
    from flatport.data_synth import lab_rig_scene
    from flatport.data_synth.lab_rig import GLASS

    rows, errs = [], {}
    seeds = _seeds(quick)
    for seed in seeds:
        s = lab_rig_scene(seed)
        t = time.perf_counter()
        res = calib.calibrate_rig(
            s.in_air, s.frames, ports=s.ports, ratio=1.333, layers=[GLASS], fix=("thickness",)
        )
        dt = time.perf_counter() - t
        n = sum(int(m.sum()) for ms in res.inliers.values() for m in ms if m is not None)
        row = dict(seed=seed, seconds=dt, rms_px=res.rms, cost_over_truth=res.rms**2 * n / _truth_ssr(s))
        sigma = float(np.sqrt(np.mean([v**2 for v in s.noise_px.values()])))
        bounds = {}  # free groups -> the CRB at the truth
        for port, members in s.ports.items():
            verdicts = res.verdicts[port]
            det = [g for g in ("normal", "distance") if verdicts[g].kind == "determined"]
            for g in ("normal", "distance"):
                if g not in det:
                    row[f"{port}_{g}"] = verdicts[g].kind
            if not det:
                continue
            free = list(res.determined[port])
            free = tuple(
                g for g in ("normal", "distance", "ratio", "thickness") if any(f.startswith(g) for f in free)
            )
            if free not in bounds:
                bounds[free] = calib.rig_cramer_rao_bound(
                    s.cameras, s.cam_from_ref, s.frames, s.ref_from_board, sigma, ports=s.ports, free=free
                )
            crb = bounds[free]
            leader = members[0]
            fit, true = _values(res.cameras[leader].port), _values(s.cameras[leader].port)
            for name in (["normal_a", "normal_b"] if "normal" in det else []) + (
                ["distance"] if "distance" in det else []
            ):
                err, std = fit[name] - true[name], crb.std[f"{port}_{name}"]
                errs.setdefault(f"{port} {name}", []).append(err / std)
                scale = 1e3 if name == "distance" else 1.0
                row[f"{port}_{name}_err"] = err * scale
                row[f"{port}_{name}_crb"] = std * scale
        print(json.dumps(dict(lab_rig_seed=row)), file=sys.stderr, flush=True)  # progress of a long run
        rows.append(row)
    summary = [
        dict(
            group=g,
            seeds=len(seeds),
            n_determined=len(z),
            rmse_over_crb=float(np.sqrt(np.mean(np.square(z)))),
            bar=1.25,
        )  # fmt: skip
        for g, z in errs.items()
    ]
    worst = max(r["cost_over_truth"] for r in rows)
    summary.append(
        dict(
            group="every fit: max cost / cost at the truth",
            seeds=len(seeds),
            n_determined=len(rows),
            rmse_over_crb=worst,
        )  # fmt: skip
    )
    return summary + rows
