"""JSON-ready dictionaries of ports and cameras, and their inverse: the one serialisation that results, rigs
and the CLI share. Lengths in metres; K and dist as OpenCV writes them."""

import numpy as np

import flatport


def jsonable(x):
    """x with numpy arrays and scalars turned into lists and Python numbers; inf and NaN become None (JSON
    has neither: null means "not determined")."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if np.isfinite(x) else None
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    return x


def port_to_dict(port):
    """{normal, distance, ratio, layers: [[thickness, ratio], ...]} of a `flatport.FlatPort`."""
    return dict(
        normal=np.asarray(port.normal).tolist(),
        distance=float(port.distance),
        ratio=float(port.ratio),
        layers=[[float(t), float(r)] for t, r in zip(port.thicknesses, port.layer_ratios, strict=True)],
    )


def port_from_dict(d):
    return flatport.FlatPort(d["normal"], d["distance"], d["ratio"], layers=[tuple(x) for x in d["layers"]])


def camera_to_dict(camera):
    """JSON-ready dict of a RefractiveCamera: K, dist, port (normal, distance, ratio, layers)."""
    return dict(
        K=np.asarray(camera.K).tolist(), dist=np.asarray(camera.dist).tolist(), port=port_to_dict(camera.port)
    )


def camera_from_dict(d, name="camera"):
    """Inverse of `camera_to_dict`; a missing key is a ValueError naming `name` and what is needed."""
    try:
        port = port_from_dict(d["port"])
        return flatport.RefractiveCamera(
            np.asarray(d["K"], np.float64), np.asarray(d["dist"], np.float64), port
        )
    except KeyError as err:
        raise ValueError(
            f"{name}: missing key {err} (needs K, dist, port{{normal, distance, ratio, layers}})"
        ) from err
