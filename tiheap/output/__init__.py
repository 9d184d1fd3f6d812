"""Rendering of density fields: colour map, bitmap font, PNG frames and movies."""
