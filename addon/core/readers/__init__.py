"""Readers: every supported file format → :class:`..take.Take`."""
