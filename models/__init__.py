"""Model files and their loaders: Baxter, furniture SDFormat files, scenario YAML."""
