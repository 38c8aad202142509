"""Checking and looking at datasets: :mod:`.validate` (schema, units, counts, cameras, manifests) and
:mod:`.preview` (MP4, contact sheet, point clouds)."""
