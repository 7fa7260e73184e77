name: ci
on:
  push:
  pull_request:
jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 90
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install (torch pinned through constraints.txt)
        run: python -m pip install -c constraints.txt -e '.[dev]'
      - name: Lint
        run: ruff check .
      - name: Tests
        run: python -m pytest -q
      - name: Re-verify the committed checkpoints
        run: python -m verifier check checkpoints/ --quiet
