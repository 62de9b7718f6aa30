"""Each built-in rig's tool-side parts (default-policy makers, doctor checks, device tables, panels),
one folder per rig, reached only through the rig's plug-in."""
