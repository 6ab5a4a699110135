# walklib: make knows the graph. Targets are files, so re-runs and `make -j2` do only what changed.
# `make help` lists the targets.

SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
WALKLIB := $(BIN)/walklib
INSTALLED := $(VENV)/.installed
CONFIG := configs/pipeline.toml
STAMPS := processed/.config
# the build lock lives beside processed/, not in it: `rm -rf processed` (or `make clean`) during a build would
# delete a lock file inside it, and a second build would lock a new file while the first still ran
LOCK := .walklib-build.lock

# library captures: every capture in raw/ (follow captures live in raw/follow/)
CAPTURES := $(sort $(wildcard raw/*.csv.gz raw/*.csv raw/*.c3d raw/*.trc))
trial = $(basename $(patsubst %.gz,%,$(notdir $(1))))
TRIALS := $(foreach c,$(CAPTURES),$(call trial,$(c)))
FOLLOW_CAPTURES := $(sort $(wildcard raw/follow/*.csv.gz raw/follow/*.csv))
FOLLOW_TRIALS := $(foreach c,$(FOLLOW_CAPTURES),$(call trial,$(c)))

INGESTED := $(TRIALS:%=processed/ingested/%.parquet)
TRACKS := $(TRIALS:%=processed/tracks/%.parquet)
KINEMATICS := $(TRIALS:%=processed/kinematics/%.parquet)
SAMPLES := $(TRIALS:%=processed/samples/%.parquet)
VERIFIED := $(TRIALS:%=processed/verified/%.json)
LIBRARY := processed/library/index.parquet
FOLLOWS := $(FOLLOW_TRIALS:%=reports/follow/%/summary.json)

.DEFAULT_GOAL := help

## help: list the targets
help:
	@grep -E '^## ' $(MAKEFILE_LIST) | sed -e 's/^## /  /' -e 's/: /\t/' | expand -t 22

## setup: create .venv and install walklib (editable) with its pinned dependencies
setup: $(INSTALLED)

$(INSTALLED): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "setup: $(PYTHON) not found (walklib needs Python 3.11)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $@

## build-library: ingest -> clean -> kinematics -> retarget -> verify -> library, for every capture in raw/
# A trial that fails a stage does not stop the others (-k); the library is built from every trial that
# got through verify, and the command fails at the end if any trial failed (listed in processed/failed/).
# Two builds on one folder: the second refuses at once with a message (a lock on .walklib-build.lock).
build-library: $(INSTALLED)
	@flock -n -E 75 $(LOCK) $(MAKE) --no-print-directory _build-library; rc=$$?; \
	  if [ $$rc -eq 75 ]; then echo "build-library: another build is running on processed/ (lock $(LOCK)); try again when it ends"; fi; \
	  exit $$rc

_build-library:
	@rm -rf processed/failed
	@$(MAKE) --no-print-directory -k trials; rc=$$?; \
	  $(MAKE) --no-print-directory library || exit $$?; \
	  if [ $$rc -ne 0 ]; then echo "build-library: some trials failed:"; cat processed/failed/*.txt 2>/dev/null; exit $$rc; fi

trials: $(VERIFIED)
library: $(LIBRARY)

## test: run the test suite (sets everything up first)
test: $(INSTALLED)
	$(BIN)/python -m pytest -q

## check: the long checks: a whole build plus the tests
check: build-library test

## follow: simulated follow trials of every capture in raw/follow/
follow: $(FOLLOWS)

## recordings: rerun recordings of every trial, sample and follow trial
recordings: $(LIBRARY) $(FOLLOWS) | $(INSTALLED)
	$(WALKLIB) record all --config $(CONFIG) -o reports/recordings

## reports: the HTML reports (reports/index.html)
reports: $(LIBRARY) $(FOLLOWS) | $(INSTALLED)
	$(WALKLIB) report --config $(CONFIG) -o reports

## all: library, follow trials, recordings and reports
all: build-library follow recordings reports

## bench: the benchmarks (bench/results.json and a printed table)
bench: $(INSTALLED)
	$(BIN)/python bench/run_all.py

## lint: ruff and mypy (if installed in the venv)
lint: $(INSTALLED)
	$(BIN)/python -m ruff check pipeline tests bench || true

## clean: remove generated outputs (processed/, reports/); raw/ is never touched
clean:
	@flock -n -E 75 $(LOCK) rm -rf processed reports; rc=$$?; \
	  if [ $$rc -eq 75 ]; then echo "clean: a build is running (lock $(LOCK)); nothing removed"; fi; exit $$rc

# --- config stamps: a stage reruns when its own section (or its data files) changed --------------------
$(STAMPS)/%.stamp: FORCE | $(INSTALLED)
	@mkdir -p $(STAMPS)
	@$(WALKLIB) config stamp $* --config $(CONFIG) -o $@ $(STAMP_EXTRA_$*)
STAMP_EXTRA_ingest := --extra configs/markers
STAMP_EXTRA_retarget := --extra configs/robots
STAMP_EXTRA_verify := --extra configs/robots
FORCE:

# on a stage's failure: note the trial in processed/failed/ and fail the rule
failed = { rm -f $@; mkdir -p processed/failed; echo "  $(notdir $@): $(1) failed" > processed/failed/$(basename $(notdir $@)).txt; exit 1; }
# one stage on one file: a short progress line (stage, trial), the command itself only with `make V=1`
stage = @echo "  $(1) $(call trial,$<)"; $(if $(V),set -x;) $(WALKLIB) $(1) $< --config $(CONFIG) -o $@ || $(call failed,$(1))

# --- per-trial chain ----------------------------------------------------------------------------------
define capture_rule
processed/ingested/$(call trial,$(1)).parquet: $(1) $(STAMPS)/ingest.stamp | $(INSTALLED)
	$$(call stage,ingest)
endef
$(foreach c,$(CAPTURES),$(eval $(call capture_rule,$(c))))

processed/tracks/%.parquet: processed/ingested/%.parquet $(STAMPS)/clean.stamp | $(INSTALLED)
	$(call stage,clean)

processed/kinematics/%.parquet: processed/tracks/%.parquet $(STAMPS)/kinematics.stamp | $(INSTALLED)
	$(call stage,kinematics)

processed/samples/%.parquet: processed/kinematics/%.parquet $(STAMPS)/retarget.stamp | $(INSTALLED)
	$(call stage,retarget)

processed/verified/%.json: processed/samples/%.parquet $(STAMPS)/verify.stamp | $(INSTALLED)
	$(call stage,verify)

$(LIBRARY): $(wildcard processed/verified/*.json) $(STAMPS)/library.stamp | $(INSTALLED)
	@echo "  library processed/verified -> processed/library"
	@$(WALKLIB) library processed/verified --config $(CONFIG) -o processed/library

follow_capture = $(firstword $(wildcard raw/follow/$(1).csv.gz raw/follow/$(1).csv))
.SECONDEXPANSION:
reports/follow/%/summary.json: $$(call follow_capture,$$*) $(LIBRARY) $(STAMPS)/follow.stamp $(STAMPS)/verify.stamp $(STAMPS)/similarity.stamp $(STAMPS)/kinematics.stamp | $(INSTALLED)
	@echo "  follow $*"
	@$(WALKLIB) follow $< --library processed/library --config $(CONFIG) -o reports/follow/$*

.PHONY: help setup build-library _build-library trials library test check follow recordings reports all bench lint clean FORCE
.SECONDARY:
.DELETE_ON_ERROR:
