"""Calls sys.exit when imported, as a badly written plugin script might."""

import sys

sys.exit(3)
