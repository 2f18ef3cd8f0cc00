"""Helpers shared by the tests (not part of the package): hand-made MDPs, a browser driver, run fixtures."""
