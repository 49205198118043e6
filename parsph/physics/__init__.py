"""Physics families, one module each: the water layer (:mod:`.water`), the soil layer
and its rheologies (:mod:`.soil`), and the coupling between them (:mod:`.coupling`)."""
