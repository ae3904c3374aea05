"""Demonstration datasets: the HDF5 schema, validation, collection and samplers."""
