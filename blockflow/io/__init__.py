"""Diagram files, the block registry and the command line."""
