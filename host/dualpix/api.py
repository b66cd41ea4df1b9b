"""The names of the Python API (``import dualpix as dp``) and the modules they live in.

``dualpix.__getattr__`` asks here the first time a name is used, so ``import dualpix`` itself
compiles and loads nothing but its own few lines.
"""

import importlib

_API = {
    "dualpix.errors": ("DualpixError",),
    "dualpix.patterns": (
        "PatternSet",
        "Placement",
        "bernoulli_signs",
        "fwht",
        "halves",
        "pack_signs",
        "unpack_signs",
    ),
    "dualpix.acquisition.scan": ("ScanPlan", "ScanSummary", "scan_single_pixel", "scan_transport"),
    "dualpix.io.acquisition_file": ("Acquisition", "read_acquisition"),
    "dualpix.io.images": ("load_image", "save_image"),
    "dualpix.hardware.sensors": ("open_sensor",),
    "dualpix.hardware.cameras": ("open_camera",),
    "dualpix.display.spec": ("open_projector",),
    "dualpix.reconstruction.metrics": ("psnr",),
    "dualpix.reconstruction.single_pixel": ("SinglePixelSettings", "reconstruct_single_pixel"),
    "dualpix.reconstruction.transport.reconstruct": (
        "TransportSettings",
        "reconstruct_transport",
        "transport_from_scan",
    ),
    "dualpix.reconstruction.transport.light_transport": (
        "LightTransport",
        "load_transports",
        "save_transports",
    ),
    "dualpix.reconstruction.transport.validation": ("ValidationReport", "validate"),
}
_HOME = {name: module for module, names in _API.items() for name in names}
__all__ = sorted(_HOME)


def resolve(name: str):
    """The public object called ``name``, imported from its module."""
    module = _HOME.get(name)
    if module is None:
        raise AttributeError(f"module 'dualpix' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
