"""flowtex: coloured fluids flowing over a mesh's surface, baked into its UV textures."""
