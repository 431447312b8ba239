"""Local flat earth: east/north metres from the squad's datum <-> latitude/longitude.

d2caf works in east/north metres; adapters and stubs that speak a protocol with latitude and
longitude (MAVLink, CCL) convert with an equirectangular projection about the scenario's datum on
a sphere of radius :data:`EARTH_RADIUS_M` (the IUGG mean radius): ``lat = lat0 + north / R`` and
``lon = lon0 + east / (R cos lat0)`` (radians). Against a great circle on the same sphere it is
off by about ``d**2 tan(lat0) / (2 R)`` metres at ``d`` metres from the datum: under 1 m within
3 km at 45 degrees. One module, so that every adapter and stub puts the same point at the same position.
"""

from __future__ import annotations

import math

__all__ = ["EARTH_RADIUS_M", "latlon_to_local", "local_to_latlon"]

EARTH_RADIUS_M = 6_371_008.8
"""Mean radius of the Earth (IUGG), the sphere of the local flat-earth projection."""


def local_to_latlon(
    datum_lat_deg: float, datum_lon_deg: float, east_m: float, north_m: float
) -> tuple[float, float]:
    """Latitude and longitude (degrees) of a point ``east_m``/``north_m`` from the datum."""
    lat = datum_lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = datum_lon_deg + math.degrees(
        east_m / (EARTH_RADIUS_M * math.cos(math.radians(datum_lat_deg)))
    )
    lon = (lon + 180.0) % 360.0 - 180.0
    return lat, lon


def latlon_to_local(
    datum_lat_deg: float, datum_lon_deg: float, lat_deg: float, lon_deg: float
) -> tuple[float, float]:
    """East and north metres from the datum of a latitude and longitude (the inverse)."""
    north = math.radians(lat_deg - datum_lat_deg) * EARTH_RADIUS_M
    dlon = (lon_deg - datum_lon_deg + 180.0) % 360.0 - 180.0
    east = math.radians(dlon) * EARTH_RADIUS_M * math.cos(math.radians(datum_lat_deg))
    return east, north
