"""The application: ``flexjoint`` command line, ``run``, ``paper``, ``sweep``, reports and figures."""
