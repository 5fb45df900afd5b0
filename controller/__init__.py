"""Online side: runs the 120 Hz rig loop from an exported bundle alone (never imports model_export)."""
