"""Pure-Python software-in-the-loop vehicle, radio channel, jammers and bearing sensor."""
