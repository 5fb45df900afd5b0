"""Host library, protocol and firmware source for the sync-pulse / photodiode microcontroller."""
