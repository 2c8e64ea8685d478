"""Studies: loading (TOML → validated studies), store (the files of a run), runner (chunks of
trials → results, progress through a callback)."""
