"""Imports a module that does not exist, as a plugin with a missing dependency does."""

import handctl_no_such_dependency  # noqa: F401

Crashy = None
