"""Robot and scene descriptions (MJCF) and presets (TOML) shipped with prioctl."""
