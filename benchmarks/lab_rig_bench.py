"""A lab's four-camera tank rig (issue 25): `data_synth.lab_rig_scene`, fitted with port groups, against the
Cramér–Rao bound at the truth.

Per seed: one fit with ports={"wall_a": (cam1, cam2), "wall_b": (cam3, cam4)}, r = 1.333 and the 6 mm glass
held; its cost against the same model's at the truth (`cost_over_truth` <= 1: no worse basin); per port and
group the fit determined (verdict "determined"), the error against the truth and the CRB sigma at the truth
(the groups the fit kept free, each camera's own noise level pooled as the fit's sigma). The summary:
RMSE / CRB over the seeds where the group was determined, against the issue's bar 1.25.
"""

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


def _value(port, group):
    if group == "distance":
        return float(port.distance)
    if group == "normal":
        return np.asarray(port.normal, np.float64)
    return None


def run_lab_rig_bench(out_dir=None, quick=False):
    from flatport import calib
    from flatport.data_synth import lab_rig_scene
    from flatport.data_synth.lab_rig import GLASS

    rows, errs = [], {}
    for seed in range(QUICK_SEEDS if quick else SEEDS):
        s = lab_rig_scene(seed)
        t = time.perf_counter()
        res = calib.calibrate_rig(
            s.in_air, s.frames, ports=s.ports, ratio=1.333, layers=[GLASS], fix=("thickness",)
        )
        dt = time.perf_counter() - t
        n = sum(int(m.sum()) for ms in res.inliers.values() for m in ms if m is not None)
        row = dict(seed=seed, seconds=dt, rms_px=res.rms, cost_over_truth=res.rms**2 * n / _truth_ssr(s))
        sigma = float(np.sqrt(np.mean([v**2 for v in s.noise_px.values()])))
        for port, members in s.ports.items():
            det = [g for g, v in res.verdicts[port].items() if v.kind == "determined" and g == "distance"]
            free = list(res.determined[port])
            if not det:
                row[f"{port}_distance"] = res.verdicts[port]["distance"].kind
                continue
            crb = calib.rig_cramer_rao_bound(
                s.cameras, s.cam_from_ref, s.frames, s.ref_from_board, sigma, ports=s.ports,
                free=tuple(g for g in ("normal", "distance", "ratio", "thickness") if any(
                    f.startswith(g) for f in free)),
            )  # fmt: skip
            leader = members[0]
            err = float(res.cameras[leader].port.distance) - float(s.cameras[leader].port.distance)
            z = err / crb.std[f"{port}_distance"]
            errs.setdefault(f"{port} distance", []).append(z)
            row[f"{port}_d_err_mm"] = err * 1e3
            row[f"{port}_d_crb_mm"] = crb.std[f"{port}_distance"] * 1e3
        rows.append(row)
    summary = [
        dict(group=g, n_determined=len(z), rmse_over_crb=float(np.sqrt(np.mean(np.square(z)))), bar=1.25)
        for g, z in errs.items()
    ]
    worst = max(r["cost_over_truth"] for r in rows)
    summary.append(
        dict(group="every fit: max cost / cost at the truth", n_determined=len(rows), rmse_over_crb=worst)
    )
    return summary + rows
