# MVSMamba's DTU dynamic fusion (D2HC-RMVSNet style): conf > 0.55, levels i = 1..10,
# dist < 0.25 i px and |diff| < 0.5 log10(max(i, 1.05)) mm; the reference depth is kept where conf > 0.75.
_target_: mvsmamba.fusion.dynamic.DynamicFusion
confidence_threshold: 0.55
first_level: 1
end_level: 11
dist_base: 0.25
diff_base: 0.5
diff_growth: log10
keep_reference_above: 0.75
confidence: final
source_chunk: 4
