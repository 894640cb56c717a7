"""The vrgps camera node (vrgps_camera.node), its wire encoder (vrgps_camera.wire) and its
frame timing (vrgps_camera.timing)."""
