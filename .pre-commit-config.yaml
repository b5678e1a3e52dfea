# The gates of `make check` on every commit, and the test suite before a push. Local hooks that
# call the tools in .venv (`make setup` installs them, at the versions pyproject.toml pins), so a
# hook and CI cannot disagree about a tool's version.
#   .venv/bin/pre-commit install --hook-type pre-commit --hook-type pre-push
#   .venv/bin/pre-commit run --all-files
default_install_hook_types: [pre-commit, pre-push]
default_stages: [pre-commit]
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (strict for service/policies)
        entry: .venv/bin/mypy
        language: system
        types_or: [python, pyi]
        pass_filenames: false  # the files and flags are in pyproject.toml
      - id: import-contracts
        name: import contracts (lint-imports)
        entry: .venv/bin/lint-imports --no-cache
        language: system
        types_or: [python, pyi]
        pass_filenames: false
      - id: pytest
        name: pytest (tests and doctests, as make test)
        entry: .venv/bin/pytest -q
        language: system
        types_or: [python, pyi, toml]
        pass_filenames: false
        stages: [pre-push]
