"""The experiments a study can run (registry), one module each, on shared pieces (base)."""
