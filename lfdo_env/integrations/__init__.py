"""Integrations with third-party training frameworks (each needs its own extra):
:mod:`lfdo_env.integrations.benchmarl` (``pip install 'lfdo_env[benchmarl]'``)."""
