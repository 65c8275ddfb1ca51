"""``python -m mvsmamba.fusion --scan-dir ... --output ...``: see :func:`mvsmamba.fusion.scan.main`."""
from mvsmamba.fusion.scan import main

main()
