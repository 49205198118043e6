"""Physics families, one module each: water (this release); soil and coupling later."""
