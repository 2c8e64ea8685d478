"""The estimation stage: Algorithm 1 (algorithm1), its contact and push sources (contacts,
push_sources), estimates as JSON (output) and the QP baselines (baselines)."""
