"""The virtual building: scene, ray-casting renderer and virtual sensors (no Qt)."""
