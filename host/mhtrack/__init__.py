"""mhtrack: real-time 3D tracking of multiple people from calibrated ceiling cameras.

Modules, one per concept: ``device`` (OpenCL), ``camera`` (calibrated camera model), ``config``
(the TOML configuration), ...; the applications, the ``mhtrack`` command among them, are in
``apps`` (docs/design.md lists them all).
"""

__version__ = "0.1.0"
