"""Aerial imagery: XYZ Web Mercator tile folders, georeferenced image import, metric oriented crops.

Format: docs/formats/tiles.md. Typical use::

    from geoloc.aerial import TileSource
    tiles = TileSource("tiles/")
    crop = tiles.crop(lat_deg, lon_deg, bearing_deg, mpp=0.2, size_px=512)  # bearing points up
"""

from geoloc.aerial.crop import AerialCrop, crop, crop_local
from geoloc.aerial.georaster import GeoRaster, read_georaster
from geoloc.aerial.importer import (
    TileRenderer,
    import_georaster,
    import_georeferenced_image,
    import_orthophotos,
    local_grid_raster,
    native_zoom,
    render_tiles,
)
from geoloc.aerial.tiles import (
    TileBounds,
    TileLayout,
    TileSource,
    TileWarning,
    read_layout,
    read_tile_rgba,
    tile_path,
    tile_pixel_latlon,
    tiles_covering,
    write_layout,
    write_tile,
)

__all__ = [
    "AerialCrop",
    "crop",
    "crop_local",
    "TileRenderer",
    "GeoRaster",
    "read_georaster",
    "import_georaster",
    "import_orthophotos",
    "local_grid_raster",
    "import_georeferenced_image",
    "native_zoom",
    "render_tiles",
    "TileBounds",
    "TileLayout",
    "TileSource",
    "TileWarning",
    "read_layout",
    "read_tile_rgba",
    "tile_path",
    "tile_pixel_latlon",
    "tiles_covering",
    "write_layout",
    "write_tile",
]
