"""Imports every environment module so that each registers its names.

Each environment family appends its own import here."""
