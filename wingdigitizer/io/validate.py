"""The checks of loaded values and options, under their old name: this module is
`wingdigitizer.validate` (a shared basic below every layer, so that the session model can
check what it stores without importing io)."""

import sys

from wingdigitizer import validate as _validate

sys.modules[__name__] = _validate
