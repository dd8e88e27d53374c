"""GeoViT: video-pretrained Vision Transformers for optical flow, stereo and two-view depth.

``geovit.load(path)`` returns an :class:`~geovit.api.Estimator` for a trained run; it is
imported on first use, so ``import geovit`` stays fast.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

__all__ = ["Estimator", "__version__", "load"]

if TYPE_CHECKING:
    from geovit.api import Estimator, load


#: submodules that ``geovit.<name>`` imports on first use (``geovit.io.write_flow(...)``)
_SUBMODULES = ("api", "io", "ops", "viz", "writers")


def __getattr__(name: str) -> Any:
    if name in ("load", "Estimator"):
        from geovit import api

        return getattr(api, name)
    if name in _SUBMODULES:
        import importlib

        return importlib.import_module(f"geovit.{name}")
    raise AttributeError(f"module 'geovit' has no attribute {name!r}")
