"""Write the GDAL-made GeoTIFFs that tests/test_terrain.py reads (reference files of another implementation).

Needs rasterio (GDAL); not run by the tests. Made with rasterio 1.4.4 / GDAL 3.10.3:
    python tests/data/geotiff/make_gdal_fixtures.py
Every raster is BASE (4 rows x 6 columns, 100..123 in row-major order; row 0 north, column 0 west unless a
file says otherwise) placed at the UTM 11N corner (500000, 4100000) with 30 m x 10 m pixels.
"""

from pathlib import Path

import numpy as np
import rasterio
from rasterio.enums import Resampling
from rasterio.transform import Affine, from_origin

HERE = Path(__file__).parent
BASE = np.arange(24, dtype=np.float64).reshape(4, 6) + 100.0
NORTH_UP = from_origin(500000.0, 4100000.0, 30.0, 10.0)


def write(name, data, dtype="float32", crs="EPSG:32611", transform=NORTH_UP, nodata=None, overviews=False, **kw):
    prof = dict(driver="GTiff", height=data.shape[0], width=data.shape[1], count=1, dtype=dtype, crs=crs, transform=transform, nodata=nodata, **kw)
    with rasterio.open(HERE / name, "w", **prof) as ds:
        ds.write(data.astype(dtype), 1)
        if overviews:
            ds.build_overviews([2], Resampling.average)
        return ds


write("utm_f32.tif", BASE, compress="deflate", predictor=3)  # the common case: metric UTM, float32
write("utm_i16_nodata.tif", np.where(BASE == 101, -32768, BASE), dtype="int16", nodata=-32768)
write("utm_u32.tif", BASE + 3e9, dtype="uint32")
write("utm_south_up.tif", BASE[::-1], transform=Affine(30.0, 0.0, 500000.0, 0.0, 10.0, 4100000.0 - 40.0))  # row 0 south
write("utm_rotated.tif", BASE, transform=Affine(30.0, 2.0, 500000.0, 1.0, -10.0, 4100000.0))
write("utm_tiled_overviews.tif", np.kron(BASE, np.ones((8, 8))), tiled=True, blockxsize=16, blockysize=16, compress="deflate", overviews=True)
write("ftus_compound.tif", BASE, crs="EPSG:2227+6360")  # California zone 3 (ftUS) + NAVD88 height (ftUS)
write("ftus_heights_unknown.tif", BASE, crs="EPSG:2227")  # feet in the plane, nothing about the heights
with rasterio.open(HERE / "utm_scaled_feet.tif", "w", driver="GTiff", height=4, width=6, count=1, dtype="uint16", crs="EPSG:32611", transform=NORTH_UP) as ds:
    ds.write(((BASE - 100.0) * 10.0).astype("uint16"), 1)  # decimetres of feet above 100 ft
    ds.scales, ds.offsets, ds.units = (0.1,), (100.0,), ("ft",)
write("geographic.tif", BASE, crs="EPSG:4326", transform=from_origin(-117.0, 37.0, 0.0003, 0.0001))
