"""The test suite (a package, so shared helpers are imported as `tests.support.…`, never by bare name)."""
