"""Paths and the vector field that leads back to them (paper section 4.2.2)."""

from .field import FieldParams, FieldReference, field, nearest
from .paths import PATH_TYPES, Ellipse, Line, Lissajous, Path, Polynomial, Spline, pack_paths

__all__ = ["FieldParams", "FieldReference", "field", "nearest", "PATH_TYPES", "Ellipse", "Line",
           "Lissajous", "Path", "Polynomial", "Spline", "pack_paths"]
