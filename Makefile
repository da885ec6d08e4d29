# The README's two commands: `make demo` and `make test`. Both run the set-up first.
VENV := .venv/bin
export PATH := $(CURDIR)/.venv/bin:$(PATH)

.PHONY: setup demo test lint bench clean

setup:
	@bash scripts/setup.sh

# Main job on an embedded default: a few warehouse_black frames -> Parquet shards -> contact sheet.
demo: setup
	$(VENV)/datagen render --scene warehouse_black --n 4 --out out/demo --shard-size 2 --workers 2 --overwrite
	$(VENV)/datagen validate out/demo
	$(VENV)/datagen preview out/demo --n 4 --out out/demo/preview.png
	@echo "demo: shards in out/demo/shards, contact sheet at out/demo/preview.png"

test: setup
	$(VENV)/ruff check .
	$(VENV)/python -m pytest

lint: setup
	$(VENV)/ruff check .

bench: setup
	$(VENV)/python bench/render.py
	$(VENV)/python bench/sensors.py
	$(VENV)/python bench/datagen.py
	$(VENV)/python bench/model.py
	$(VENV)/python bench/train.py

clean:
	rm -rf out .pytest_cache
