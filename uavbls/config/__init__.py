"""Configuration: the typed schemas behind every YAML group, their registration, composition and validation."""
