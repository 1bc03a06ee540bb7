"""The shipped simulation scenarios (TOML files) and the loader for any scenario file.

``load("paper")`` loads a shipped scenario by name; ``load("my.toml")`` a file.
Run ``rfbump simulate --list-scenarios`` to see the names. (The loader is
:mod:`rfbump.sim.shipped`; this package holds the files.)
"""

from rfbump.sim.shipped import SCENARIO_DIR, load, names, path_of

__all__ = ["SCENARIO_DIR", "load", "names", "path_of"]
