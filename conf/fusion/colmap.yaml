# data=colmap: the MVSNet/CasMVSNet geometric filter (a relative depth test, whatever the scene's units) on the
# network's ranking confidence (docs/confidence.md): kept where it exceeds the checkpoint's threshold for the run's
# view count (its record: mvsmamba-fusion-thresholds; 0.5 at 5 views where it records none) and at least 3 sources
# agree within 1 px and 1 % of depth. Chosen at 5 views on 9 rendered views of packaged photographs on a tilted
# plane and on 10 photos posed by COLMAP (docs/confidence.md). The DTU and Tanks protocols keep the paper's
# confidence (fusion/dtu.yaml, tanks.yaml).
defaults:
  - standard
  - _self_
confidence: ranking
confidence_threshold: checkpoint
min_sources: 3
