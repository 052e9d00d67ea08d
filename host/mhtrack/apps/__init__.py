"""The applications: the ``mhtrack`` command (:mod:`~mhtrack.apps.cli`) and the jobs its
sub-commands run (``track``, ``demo``, ``detect``, the thesis's §5.5 experiment). They are built
on the library around them, which never imports them."""
