"""The finger's tool-side parts: its default-policy maker, doctor checks, DBC and status line."""
