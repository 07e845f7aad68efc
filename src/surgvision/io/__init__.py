"""Input and output at the edges: atomic writes, COCO, GeoJSON, JSON validation."""
