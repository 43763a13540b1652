"""Sharded triangulation (the point axis over 2 CPU devices) equals the unsharded one.

Runs in a subprocess: the device count is fixed when JAX starts (XLA_FLAGS). Tolerance: exact up to
rounding of differently vectorised arithmetic, SHARD_ATOL = 1e-9 (m, px).
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    import flatport.reconstruct as rc
    from flatport.data_synth.rig import stereo_rig, stereo_scene_points
    assert len(jax.devices()) == 2, jax.devices()
    rig = stereo_rig(baseline=0.25)
    sp = stereo_scene_points(rig, 301, seed=4)  # odd: exercises the padding
    uv_l, uv_r = sp.pixels_left.copy(), sp.pixels_right.copy()
    uv_l[7] = np.nan
    for method in ("midpoint", "refined"):
        a = rc.triangulate(rig, uv_l, uv_r, method=method, sigma_px=0.2)
        b = rc.triangulate(rig, uv_l, uv_r, method=method, sigma_px=0.2, devices=jax.devices(), chunk=64)
        # devices= honoured: the result lives on the two-device mesh (default placement: one device)
        assert len(b.points.sharding.device_set) == 2
        for x, y in zip(a, b):
            if x is not None:
                np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-9)
        assert not bool(b.valid[7]) and int(np.sum(b.valid)) == 300
    print("OK")
    """
)


@pytest.mark.slow  # minutes of a loaded 2-core run: .ci/run runs it (make test's 10-minute budget)
def test_sharded_equals_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    root = Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
    r = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, cwd=root, timeout=300
    )
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr[-3000:]
