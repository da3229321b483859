# racer5: the declared defaults are tuned for it; nothing to override.
params: {}
