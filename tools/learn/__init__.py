"""The learning layer: generic algorithms and where they run, named by no rig."""
