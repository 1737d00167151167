"""Compliant vertex contact (Eqs. 28-31)."""

from .model import DAMPING_MODELS, ContactParams, shell_contact, vertex_contact_force

__all__ = ["DAMPING_MODELS", "ContactParams", "shell_contact", "vertex_contact_force"]
