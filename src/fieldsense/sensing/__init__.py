"""What a sensor sees: footprints of the infrared and point sensors, and readings of a field."""
