"""JSON-ready dictionaries of ports and cameras, and their inverse: the one serialisation that results, rigs
and the CLI share. Lengths in metres; K and dist as OpenCV writes them."""

from collections.abc import Mapping

import numpy as np

import flatport


def jsonable(x: object) -> object:
    """x with numpy arrays and scalars turned into lists and Python numbers; inf and NaN become None (JSON
    has neither: null means "not determined")."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray) or (hasattr(x, "__array__") and hasattr(x, "dtype")):  # numpy, jax
        return jsonable(np.asarray(x).tolist())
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


def port_from_dict(p):
    """Inverse of `port_to_dict`; layers may be left out (no slabs)."""
    if not isinstance(p, dict):
        raise ValueError(f"port must be an object, got {type(p).__name__}")
    layers = p.get("layers", [])
    if not isinstance(layers, list | tuple) or not all(isinstance(x, list | tuple) for x in layers):
        raise ValueError(f"port.layers must be a list of [thickness, ratio] pairs, got {layers!r}")
    return flatport.FlatPort(p["normal"], p["distance"], p["ratio"], layers=[tuple(x) for x in layers])


def camera_to_dict(camera: flatport.RefractiveCamera) -> dict:
    """JSON-ready dict of a RefractiveCamera: K, dist, port (normal, distance, ratio, layers)."""
    return dict(
        K=np.asarray(camera.K).tolist(), dist=np.asarray(camera.dist).tolist(), port=port_to_dict(camera.port)
    )


def camera_from_dict(d: Mapping, name: str = "camera") -> flatport.RefractiveCamera:
    """RefractiveCamera from `camera_to_dict`'s dict; ValueError naming the key for anything that cannot be
    right (missing keys, non-numbers, NaN, a zero normal, a distance or ratio <= 0). dist and port.layers may
    be left out (no distortion, no slabs)."""
    if not isinstance(d, dict):
        raise ValueError(f"{name}: expected an object with K, dist, port, got {type(d).__name__}")
    keys = "needs K, dist, port{normal, distance, ratio, layers}"
    try:
        port = port_from_dict(d["port"])
        return flatport.RefractiveCamera(d["K"], d.get("dist", []), port)
    except KeyError as err:
        raise ValueError(f"{name}: missing key {err} ({keys})") from None
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: {err}") from None
