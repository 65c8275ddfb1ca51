# MVSNet / CasMVSNet filter: conf > 0.9 and >= 5 sources with dist < 1 px and |diff| / depth < 0.01.
_target_: mvsmamba.fusion.standard.StandardFusion
confidence_threshold: 0.9
min_sources: 5
max_dist: 1.0
max_relative_diff: 0.01
confidence: final
source_chunk: 4
