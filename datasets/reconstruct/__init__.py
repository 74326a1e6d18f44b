"""CPU reconstruction: SfM (pycolmap), multi-view stereo and depth fusion into a proxy.

``mvframe reconstruct SCENE|IMAGES --out SCENE`` runs :class:`CpuReconstructor` (``cpu``);
``mvframe bench reconstruct`` runs :class:`ReconstructBenchmark`.
"""

from __future__ import annotations

from .bench import ReconstructBenchmark
from .pipeline import CpuReconstructor, ReconstructParams, load_depth_map

RECONSTRUCTORS: list[type] = [CpuReconstructor]
BENCHMARKS: list[type] = [ReconstructBenchmark]

__all__ = ["BENCHMARKS", "RECONSTRUCTORS", "CpuReconstructor", "ReconstructBenchmark",
           "ReconstructParams", "load_depth_map"]
