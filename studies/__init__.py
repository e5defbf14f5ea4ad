"""Studies that compose record + replay over many runs (Sections 4-5 of the paper, and beyond):
Monte Carlo bias/RMSE with consistency and the PCRLB, parameter mismatch, sensitivity."""
