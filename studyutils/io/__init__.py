"""External data: the registry of real files, seabed grid loaders, sonar file readers."""
