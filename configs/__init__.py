"""The shipped configurations: ``default.toml`` and the thesis's experiments as simulator
scenarios in ``scenarios/`` (package data of ``mhtrack.configs``)."""
