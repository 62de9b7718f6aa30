"""The FES elbow's tool-side parts: its default-policy maker and doctor checks."""
