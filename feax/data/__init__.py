"""Scene data: the file format, datasets, rasters, generators and converters."""
