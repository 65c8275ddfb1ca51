# data=eth3d: the dynamic fusion the paper uses on ETH3D, following MVSFormer++ (its defaults, confidence 0.5 for
# every scene): levels i = 2..10, dist < i/4 px and relative |diff| < i/1300, kept where at least i sources agree at
# level i; the final-stage confidence; no reference-depth override.
_target_: mvsmamba.fusion.dynamic.DynamicFusion
confidence_threshold: 0.5
first_level: 2
end_level: 11
dist_base: 0.25
diff_base: 0.000769230769230769
diff_growth: linear
relative_diff: true
keep_reference_above: null
confidence: final
source_chunk: 4
