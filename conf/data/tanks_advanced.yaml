# Tanks-and-Temples, the advanced set (same layout and protocol as data=tanks).
defaults:
  - tanks
test_scans: ${pkg_path:data/lists/tanks/advanced.txt}
