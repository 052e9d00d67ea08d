"""OpenCL C sources of mhtrack, shipped as package data (see ``mhtrack.device``)."""
