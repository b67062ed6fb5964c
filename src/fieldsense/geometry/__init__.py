"""Where things are: the area and its grid, sensor poses and attitudes, WGS 84 geodesy."""
