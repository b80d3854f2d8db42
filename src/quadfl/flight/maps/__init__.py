"""Built-in CSV column maps of :mod:`quadfl.flight.readers` (``--map NAME``): one TOML file each."""
