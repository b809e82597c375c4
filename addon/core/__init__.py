"""The pose core: maths, readers, network and filter. Plain numpy; never imports bpy."""
