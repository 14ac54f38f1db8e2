"""Model no more than a scene needs: the cases of the model-economy study.

Every built-in scene on a coarse mesh (``COARSE``) and a few variants that switch a piece of
physics off or on (``VARIANTS``); ``demos/model_economy.py`` takes their inventories
(:func:`contactdamage.post.inventory.inventory`) and the tests check them.
"""

# Coarse meshes of the built-in scenes for a quick inventory (the scene's own otherwise).
COARSE = {
    "brazilian": ["geometry.mesh_size=0.008", "geometry.fine_size=5e-4"],
    "hertz": ["geometry.mesh_size=0.02", "geometry.fine_size=1e-3"],
    "hertz_block": ["geometry.mesh_size=0.02", "geometry.fine_size=1e-3",
                    "geometry.coarse_size=0.2"],
    "notched_bar": ["geometry.mesh_size=0.01"],
}

# Variants (label, built-in scene, overrides) that switch a piece of physics on or off.
VARIANTS = [
    ("notched_bar/local", "notched_bar", ['model.regularisation="local"']),
    ("notched_bar/integral", "notched_bar", ['model.regularisation="integral"']),
    ("block_compression/newton", "block_compression", ['solver.scheme="newton"']),
    ("block_compression_friction/mu=0", "block_compression_friction", ["contact.0.friction=0.0"]),
    ("two_blocks/matched", "two_blocks", ['geometry.interface="matched"']),
    ("mindlin/mu=0", "mindlin", ["contact.0.friction=0.0"]),
    ("two_blocks/diagonal=left", "two_blocks",
     ['geometry.cell="triangle"', 'geometry.diagonal="left"']),
]
