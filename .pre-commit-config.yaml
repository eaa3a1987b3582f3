# pre-commit install: ruff lints each commit with the settings of pyproject.toml's
# [tool.ruff]; the rev matches the ruff pin of the test extra.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.5
    hooks:
      - id: ruff-check
