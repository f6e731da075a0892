"""lzbench.sim: the synthetic aerial-LiDAR world (see docs/synthetic-world.md).

materials   surface materials (id, landable, reflectance, return kind)
scene       vertex heightfield scenes and shape operations (buildings, trees, ponds, rocks, ...)
raycast     exact bilinear-heightfield ray casting with a max-pyramid for empty-space skipping
sensors     Velodyne VLP-16, Livox Avia (Risley prisms) and an ALS oscillating-mirror scanner
returns     hits -> returns: dropouts, water glints, vegetation partial returns, intensity, noise
flight      survey / loop / line trajectories, 10 Hz poses, optional SLAM-like pose noise
groundtruth the LZ rule (landable material, slope, roughness, clearance), on the scene grid and on points
asprs       materials as ASPRS classes; the ASPRS-class labelling with the same LZ definition
randomise   domain randomisation: per-flight draws of sensor, flight and terrain settings
terrain     terrain primitives: rolling ground, trees, parking lots, roads, ponds, sea, houses, parcels
layouts     each part's terrain recipe, built from the terrain primitives
presets     the preset table: holyrood-paradise-sim, lighthouse-bell412-sim, hkairport-amtown-sim,
            als-survey-sim, and each as <name>-dr (domain-randomised)
generate    writes the SemanticKITTI tree (`lzbench generate`, datasets/synthetic.py)
preview     top-down pictures (intensity, materials, labels)
"""
