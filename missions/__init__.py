"""Mission, experiment and fleet files (TOML) that ship with SPOC fleet.

This folder is data; it is a package only so that installed copies can find the files.
"""
