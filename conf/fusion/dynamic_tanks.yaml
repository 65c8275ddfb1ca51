# MVSMamba's per-scene Tanks-and-Temples dynamic fusion (table in mvsmamba.fusion.dynamic.TANKS_SETTINGS):
# confidence = product of the four stage confidences, levels [s, fusion_views), dist < i dist_base,
# |diff| < i diff_base. Pick the scene: fusion.scene=Horse; fusion_views null = 11 intermediate / 16 advanced.
_target_: mvsmamba.fusion.dynamic.tanks_dynamic_fusion
scene: Family
fusion_views: null
