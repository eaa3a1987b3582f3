"""BenchMARL's hydra configs of the lfdo tasks (``task/lfdo/<name>.yaml``); found through
the search-path plugin in ``hydra_plugins/lfdo_benchmarl``."""
