"""Hydra search-path plugin: BenchMARL's ``python -m benchmarl.run task=lfdo/<name>``
finds the lfdo tasks.

Hydra imports every module of the ``hydra_plugins`` namespace package when an app starts.
For BenchMARL's apps (a search path that holds BenchMARL's configs) this plugin appends
``pkg://lfdo_env.integrations.benchmarl_conf`` (``task/lfdo/*.yaml``) and registers the
tasks in BenchMARL's task registry; for any other hydra app it does nothing.
"""

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

CONF = "pkg://lfdo_env.integrations.benchmarl_conf"


class LfdoBenchmarlSearchPathPlugin(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        paths = [e.path or "" for e in search_path.get_path()]
        if not any("benchmarl" in p for p in paths) or CONF in paths:
            return
        search_path.append(provider="lfdo_env", path=CONF)
        from lfdo_env.integrations.benchmarl import register_tasks

        register_tasks()
