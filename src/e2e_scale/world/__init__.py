"""The synthetic driving world: geography, road networks, the driver, session plans and the camera renderer
(camera model, palette, rings, scene builder, scene index, rasteriser)."""
