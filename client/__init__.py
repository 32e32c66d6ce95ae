"""The wire contract between vehicles and the M2DA service: Zenoh key expressions, message
types and codecs, and a small Python client. Imports nothing else of this project."""
