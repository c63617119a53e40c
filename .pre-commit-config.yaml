# `pre-commit install` once; then every commit runs what `make lint` and .ci/run run.
# local hooks: the versions are the venv's, pinned in pyproject.toml's lint extra.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (rkbcal/)
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
