"""CPU reconstruction: SfM (pycolmap), multi-view stereo and depth fusion into a proxy."""

RECONSTRUCTORS: list[type] = []
BENCHMARKS: list[type] = []
