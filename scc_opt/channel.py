"""Channel maps, in one public namespace: read and write a CKM, convert a ray tracer's
radio map (design.md, "Channel models" and "Ray-traced channel maps").

>>> from scc_opt.channel import from_sionna  # doctest: +SKIP
>>> ckm = from_sionna(radio_map, bs=(0, -200, 25), altitude=30).map  # doctest: +SKIP

The definitions live in :mod:`scc_opt.model.channel` and :mod:`scc_opt.model.raytrace`;
this module only gathers them (it is above no layer and imports only the model).
"""

from .model.channel import ChannelMap, load_channel_map, map_toml
from .model.raytrace import (
    RayTracedMap,
    compute_radio_map,
    find_llvm,
    from_sionna,
    import_sionna,
    offset_from_path_gain,
)

__all__ = [
    "ChannelMap",
    "load_channel_map",
    "map_toml",
    "RayTracedMap",
    "from_sionna",
    "offset_from_path_gain",
    "compute_radio_map",
    "import_sionna",
    "find_llvm",
]
