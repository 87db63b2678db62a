# pre-commit install   (then ruff and mypy run on every commit; `pre-commit run --all-files` by hand)
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff
        entry: ruff check
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false  # mypy checks torchparam/ as pyproject.toml configures it
