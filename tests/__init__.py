"""The feax test suite: a package, so shared helpers import as ``tests.helpers`` (pytest runs with
--import-mode=importlib, which puts no test folder on sys.path)."""
