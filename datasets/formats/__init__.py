"""Capture formats: adapters that read them into scenes and exporters that write them.

Adapters: ``colmap`` (sparse models, text or binary), ``transforms`` (nerfstudio,
instant-ngp, NeRF-synthetic), ``sibr`` (bundler layout), ``raw`` (camera RAW folders),
``mvframe`` (native scene folders). Exporters: ``colmap`` (text project) and ``transforms``
(nerfstudio).
"""

from __future__ import annotations

from .colmap import ColmapAdapter
from .exporters import ColmapExporter, TransformsExporter
from .native import NativeAdapter
from .raw import RawAdapter
from .sibr import SibrAdapter
from .transforms import TransformsAdapter

ADAPTERS: list[type] = [NativeAdapter, ColmapAdapter, TransformsAdapter, SibrAdapter,
                        RawAdapter]
EXPORTERS: list[type] = [ColmapExporter, TransformsExporter]

__all__ = ["ADAPTERS", "EXPORTERS", "ColmapAdapter", "ColmapExporter", "NativeAdapter",
           "RawAdapter", "SibrAdapter", "TransformsAdapter", "TransformsExporter"]
