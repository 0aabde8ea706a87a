"""Where the synthetic world is: real city coordinates in Europe and North America."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Region:
    name: str
    country: str  # ISO 3166-1 alpha-2
    lat: float  # deg, origin of the region's map frame
    lon: float  # deg
    speed_kph_motorway: float = 120.0


#: The catalogue: 24 cities in 15 countries, all right-hand traffic, hundreds of km apart.
REGIONS: tuple[Region, ...] = (
    Region("berlin", "DE", 52.5200, 13.4050, 130.0),
    Region("munich", "DE", 48.1374, 11.5755, 130.0),
    Region("hamburg", "DE", 53.5511, 9.9937, 130.0),
    Region("paris", "FR", 48.8566, 2.3522),
    Region("lyon", "FR", 45.7640, 4.8357),
    Region("madrid", "ES", 40.4168, -3.7038),
    Region("barcelona", "ES", 41.3851, 2.1734),
    Region("rome", "IT", 41.9028, 12.4964),
    Region("milan", "IT", 45.4642, 9.1900),
    Region("amsterdam", "NL", 52.3676, 4.9041, 100.0),
    Region("brussels", "BE", 50.8503, 4.3517),
    Region("vienna", "AT", 48.2082, 16.3738),
    Region("zurich", "CH", 47.3769, 8.5417),
    Region("stockholm", "SE", 59.3293, 18.0686, 110.0),
    Region("warsaw", "PL", 52.2297, 21.0122),
    Region("prague", "CZ", 50.0755, 14.4378),
    Region("copenhagen", "DK", 55.6761, 12.5683, 110.0),
    Region("new-york", "US", 40.7128, -74.0060, 105.0),
    Region("chicago", "US", 41.8781, -87.6298, 105.0),
    Region("san-francisco", "US", 37.7749, -122.4194, 105.0),
    Region("detroit", "US", 42.3314, -83.0458, 105.0),
    Region("toronto", "CA", 43.6532, -79.3832, 100.0),
    Region("montreal", "CA", 45.5019, -73.5674, 100.0),
    Region("mexico-city", "MX", 19.4326, -99.1332, 100.0),
)
