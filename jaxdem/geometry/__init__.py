"""Exact contact geometry (manifold3d, host side): the GeoDEM ground truth."""

from .exact import (FIELDS, ContactGeometry, exact_pair_contact, exact_pair_contacts,
                    exact_pair_expansions, exact_plane_contact, exact_plane_contacts)

__all__ = ["FIELDS", "ContactGeometry", "exact_pair_contact", "exact_pair_contacts",
           "exact_pair_expansions", "exact_plane_contact", "exact_plane_contacts"]
