"""Global descriptors and the localization network L; local features and LightGlue matching."""
