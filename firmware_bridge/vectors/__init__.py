"""Shared protocol test vectors (vectors.txt) and their generator."""
