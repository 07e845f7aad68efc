"""Input and output at the edges: atomic writes, JSON, COCO, GeoJSON, model files, images, figures.

Every reader validates what it reads and raises :class:`~surgvision.errors.InputError` naming the
file and the field; every writer is atomic (temp file + rename).
"""

from surgvision.io.atomic import atomic_path, write_bytes, write_json, write_text
from surgvision.io.coco import annotation_mask, decode_mask, encode_mask, read_instances, read_results
from surgvision.io.geojson import ground_truth_geojson, location_map_geojson, read_instruments, write_geojson
from surgvision.io.images import is_black, list_images, read_depth, read_image_size, read_mask, read_rgb
from surgvision.io.jsonfile import read_json
from surgvision.io.modelfile import read_class_names, read_meta, read_npz, write_npz

__all__ = ["annotation_mask", "atomic_path", "decode_mask", "encode_mask", "ground_truth_geojson", "is_black",
           "list_images", "location_map_geojson", "read_class_names", "read_depth", "read_image_size",
           "read_instances", "read_instruments", "read_json", "read_mask", "read_meta", "read_npz", "read_results",
           "read_rgb", "write_bytes", "write_geojson", "write_json", "write_npz", "write_text"]
