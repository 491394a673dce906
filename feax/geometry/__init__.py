"""Pure, batched tensor geometry: SE(2), boxes and footprints, polygons, curvature, SDF."""
