"""`Navigation` lives in the headless model (`wingdigitizer.digitize.navigation`).

Kept as an import path for GUI code; widgets subscribe to its `Signal` events.
"""

from wingdigitizer.digitize.navigation import Navigation

__all__ = ["Navigation"]
