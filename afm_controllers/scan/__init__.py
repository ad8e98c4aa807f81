"""The virtual AFM scan (docs/scan.md): two lateral closed loops raster a sample, imaged.

ROS-free.  :mod:`.samples` (height maps), :mod:`.gwyddion` (``.gwy``/``.gsf``/``.npy``/PNG
files in Gwyddion's conventions), :mod:`.raster` (both axes' references per step),
:mod:`.imaging` (the image as an instrument forms it), :mod:`.image_metrics` (what a user
measures on it), :mod:`.schema` (the ``scanner`` parameters), :mod:`.engine` (the offline
scan: both axes side by side), :mod:`.graph` (the ROS graph's parameter file, the image
from a bag), :mod:`.output` (``scan.gwy``, PNGs, ``metrics.json``, ``report.md``).
"""
