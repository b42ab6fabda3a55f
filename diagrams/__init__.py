"""Builders that wire fbl-drake blocks into Drake Diagrams, and rendering."""
