"""Integrations with third-party training frameworks, each imported only when used and
each needing its framework installed:

- :mod:`lfdo_env.integrations.benchmarl`: BenchMARL tasks (``pip install 'lfdo_env[benchmarl]'``);
- :mod:`lfdo_env.integrations.supersuit`: SuperSuit's vector env for SB3, seeded;
- :mod:`lfdo_env.integrations.tianshou`: every follower as one env of a Tianshou vector env.
"""
