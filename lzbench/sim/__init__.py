"""lzbench.sim: the synthetic aerial-LiDAR world (see docs/synthetic-world.md).

materials   surface materials (id, landable, reflectance, return kind)
scene       vertex heightfield scenes and shape operations (buildings, trees, ponds, rocks, ...)
raycast     exact bilinear-heightfield ray casting with a max-pyramid for empty-space skipping
sensors     Velodyne VLP-16 and Livox Avia (Risley prisms) firing models
returns     hits -> returns: dropouts, water glints, vegetation partial returns, intensity, noise
flight      survey / loop / line trajectories, 10 Hz poses, optional SLAM-like pose noise
groundtruth the LZ rule (landable material, slope, roughness, clearance)
terrain     terrain primitives: rolling ground, trees, parking lots, roads, ponds, sea, houses, parcels
layouts     each part's terrain recipe, built from the terrain primitives
presets     the preset table: holyrood-paradise-sim, lighthouse-bell412-sim, hkairport-amtown-sim
generate    writes the SemanticKITTI tree (`lzbench generate`, datasets/synthetic.py)
preview     top-down pictures (intensity, materials, labels)
"""
