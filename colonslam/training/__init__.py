"""Training the localization network L: pair mining, the loop, checkpoints."""
