"""Thin host wrappers of the OpenCL kernels, one module per ``kernels/<name>.cl``.

Each wrapper takes a :class:`mhtrack.device.Device`, keeps its device buffers between frames, and
documents the shapes, dtypes and units of the arrays it accepts and returns.
"""
