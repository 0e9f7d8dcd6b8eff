"""Aurora (PCC-RL congestion control) case study."""
