# data=colmap: the MVSNet/CasMVSNet geometric filter (a relative depth test, whatever the scene's units) on the
# network's ranking confidence (docs/confidence.md): kept where it exceeds 0.5 and at least 3 sources agree within
# 1 px and 1 % of depth. Chosen on 9 rendered views of packaged photographs on a tilted plane (256x320, the shipped
# network): 84 % of the surface, 98.6 % of the points within 1 % of depth; the paper's confidence at its 0.9 there
# keeps 2 % of the surface. The DTU and Tanks protocols keep the paper's confidence (fusion/dtu.yaml, tanks.yaml).
defaults:
  - standard
  - _self_
confidence: ranking
confidence_threshold: 0.5
min_sources: 3
