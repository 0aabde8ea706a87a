"""The synthetic driving world: geography, road networks, the driver, ODD and the camera renderer."""
