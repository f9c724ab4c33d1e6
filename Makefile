# Radiosity for Blender -- developer entry points.
# `make demo` bakes the demo scenes headless; `make test` runs the test suite.
# Both create the pinned virtual environment (.venv) themselves.

# The bpy wheel needs one exact Python: bpy 5.0.1 (requirements.txt) is for Python 3.11,
# bpy 5.3 (requirements-bpy53.txt) for Python 3.13.  Python 3.11 is preferred
# (python3.11, or python3 if it is 3.11, or pyenv's 3.11), else Python 3.13 the same way;
# where neither exists, `make venv` stops with one line that says what to install.
# Override with PYTHON=... REQUIREMENTS=...
_pyver = $(shell $(1) -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)
_find_python = $(firstword $(foreach c,$(2),$(if $(filter $(1),$(call _pyver,$(c))),$(c))))
PYENV_ROOT_DIR := $(shell pyenv root 2>/dev/null)
ifeq ($(origin PYTHON311),undefined)
  PYTHON311 := $(call _find_python,3.11,python3.11 python3 \
                 $(wildcard $(PYENV_ROOT_DIR)/versions/3.11*/bin/python3.11))
endif
ifeq ($(origin PYTHON),undefined)
  ifneq ($(PYTHON311),)
    PYTHON := $(PYTHON311)
    REQUIREMENTS ?= requirements.txt
  else
    PYTHON := $(call _find_python,3.13,python3.13 python3 \
                 $(wildcard $(PYENV_ROOT_DIR)/versions/3.13*/bin/python3.13))
    REQUIREMENTS ?= $(if $(PYTHON),requirements-bpy53.txt,requirements.txt)
  endif
endif
PYTHON_VERSION := $(if $(PYTHON),$(call _pyver,$(PYTHON)))
REQUIREMENTS ?= $(if $(filter 3.13,$(PYTHON_VERSION)),requirements-bpy53.txt,requirements.txt)
VENV   ?= .venv
PY      = $(VENV)/bin/python

.PHONY: venv which-python test test-compat bench bench-furnace bench-formfactors bench-accuracy bench-refine bench-gloss bench-real bench-scale bench-split bench-scenes clean fuzz

NO_PYTHON = no Python 3.11 or 3.13 found$(if $(PYTHON), ($(PYTHON) $(if $(PYTHON_VERSION),is \
  Python $(PYTHON_VERSION),does not run))): install \
  Python 3.11 (for bpy 5.0) or Python 3.13 (for bpy 5.3), e.g. apt install python3.11-venv, \
  brew install python@3.11 or pyenv install 3.11
CHOSEN = make: Python $(PYTHON_VERSION) ($(PYTHON)) with $(REQUIREMENTS)

# Which Python and requirements `make venv` takes (or the one line saying what to install).
which-python:
	$(if $(filter 3.11 3.13,$(PYTHON_VERSION)),,$(error $(NO_PYTHON)))
	@echo "$(CHOSEN)"

$(VENV)/.installed: $(REQUIREMENTS)
	$(if $(filter 3.11 3.13,$(PYTHON_VERSION)),,$(error $(NO_PYTHON)))
	@echo "$(CHOSEN)"
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# Tried up to three times: a download cut off by the network is the usual failure.
	$(PY) -m pip install --quiet -r $(REQUIREMENTS) || (sleep 5; $(PY) -m pip install --quiet -r $(REQUIREMENTS)) \
		|| (sleep 10; $(PY) -m pip install --quiet -r $(REQUIREMENTS))
	touch $@

venv: $(VENV)/.installed

test: venv
	$(PY) -m pytest -q tests

# The Blender-facing tests again on bpy 4.2 LTS (Python 3.11, .venv-bpy42) and bpy 5.3
# (Python 3.13 from pyenv, .venv-bpy53), one pytest process per version; a version whose
# Python is missing is skipped with a message. See tools/test_compat.py.
test-compat:
	$(or $(PYTHON),python3) tools/test_compat.py

# Benchmarks print their numbers (they are not tests). Benchmark scenes go to RSCENES.
RSCENES ?= /tmp/rscenes
bench: venv
	$(PY) tests/benchmarks/bench_core.py

bench-formfactors: venv
	$(PY) tests/benchmarks/bench_formfactors.py

# The progressive solve's own noise in a closed furnace box (every face glowing), default
# rays and tolerance 1e-3, with and without the patch filter.
bench-furnace: venv
	$(PY) tests/benchmarks/bench_furnace.py

# Time to 2 % per vertex, add-on vs Cycles side by side: the published Cornell box with both
# blocks (headline) and the block-less box, at SIZES quads per wall (two Cycles references
# per box, noise-corrected, cached in ~/.cache/radiosity-bench/).
SIZES ?= 8 16 32
bench-accuracy: venv
	RSCENES=$(RSCENES) nice -n 10 $(PY) tests/benchmarks/bench_accuracy.py $(SIZES)

bench-refine: venv
	$(PY) tests/benchmarks/bench_refine.py

# What a Principled BSDF passes on (its base under the specular layer + the layer's own
# gloss), measured in Cycles' closed furnace against core.principled's tables; GLOSS_FULL=1
# for the whole roughness x F0 grid the tables came from (about 5 minutes).
bench-gloss: venv
	$(PY) tests/benchmarks/bench_gloss.py $(if $(GLOSS_FULL),--full)

# Bake randomly generated bad and odd scenes with the CLI (degenerate faces, huge / tiny /
# infinite scales, NaN, n-gons, instances, far objects): each must bake finite colors or
# fail with a one-line message, never a traceback or a silent black object.  Not part of
# `make test` (about 2 s a scene): FUZZ_COUNT=200 FUZZ_SEED=7 make fuzz for a longer run.
FUZZ_COUNT ?= 24
FUZZ_SEED  ?= 0
fuzz: venv
	$(PY) tools/fuzz.py --count $(FUZZ_COUNT) --seed $(FUZZ_SEED)

# Realistic scenes (tests/benchmarks/scenes.py, built into $(RSCENES)) baked with the CLI at
# default settings vs two Cycles seeds, noise-corrected per vertex (references cached in
# ~/.cache/radiosity-bench/). SCENES=a,b,c,d (or scene names); JSON=out.json to diff runs.
SCENES  ?= a,b,c,d
JSON    ?=
bench-real: venv
	RSCENES=$(RSCENES) nice -n 10 $(PY) tests/benchmarks/bench_real.py --scenes $(SCENES) $(if $(JSON),--json $(JSON)) $(if $(LIGHT),--light)

# Direct and indirect light per object against Cycles, apart (which half of the light is
# off): SPLIT="cornell_blocks_n8 cornell_blocks_n8_drop50" by default.
SPLIT ?= cornell_blocks_n8 cornell_blocks_n8_drop50
bench-split: venv
	RSCENES=$(RSCENES) nice -n 10 $(PY) tests/benchmarks/bench_split.py $(SPLIT)

# Production scale: the procedural atrium at ~250k and ~1M triangles baked with the CLI;
# per-phase seconds, rays, rays/s, wall time and peak memory. SCALE=atrium_250k to run one;
# CLI_ARGS="--quality draft" passes options to the CLI; BENCH_SCALE_TIMEOUT=600 kills slow bakes.
SCALE ?= atrium_250k,atrium_1m
bench-scale: venv
	RSCENES=$(RSCENES) nice -n 10 $(PY) tests/benchmarks/bench_scale.py --scenes $(SCALE) $(if $(JSON),--json $(JSON)) $(if $(CLI_ARGS),-- $(CLI_ARGS))

# (Re)build every benchmark scene into $(RSCENES) (the benches build missing ones themselves).
bench-scenes: venv
	nice -n 10 $(PY) tests/benchmarks/scenes.py --out $(RSCENES)

clean:
	rm -rf dist demo_blend/out .pytest_cache

# --- Packaging and demo scenes -------------------------------------------------
.PHONY: extension demo-scenes

# Fetch the pinned, sha256-verified embreex wheels, then validate and build one zip
# per platform into dist/ with Blender's own blender_ext.py (from the bpy wheel).
extension: venv
	$(PY) tools/build_extension.py

# Regenerate demo_blend/cornell_box.blend and demo_blend/courtyard.blend with bpy 4.2
# LTS, the oldest Blender we support: its files open in 4.2 to 5.3 (5.x files do not
# open in 4.2).
VENV42 ?= .venv-bpy42
$(VENV42)/.installed: requirements-bpy42.txt
	$(or $(PYTHON311),python3.11) -m venv $(VENV42)
	$(VENV42)/bin/python -m pip install --quiet --upgrade pip
	$(VENV42)/bin/python -m pip install --quiet -r requirements-bpy42.txt
	touch $@

demo-scenes: $(VENV42)/.installed
	$(VENV42)/bin/python demo_blend/make_demo_scenes.py

# --- Demo: bake headless, then a picture of only the baked colors ---------------
.PHONY: demo docs-picture

# Every scene listed here is baked with the CLI and pictured from its camera; make demo
# tries them all and fails, naming them, if any did not bake or render.
DEMOS      ?= cornell_box courtyard
DEMO_OUT   ?= demo_blend/out
DEMO_FLAGS ?= --quality high
# The courtyard's sun shadows cross its coarse faces: adaptive refinement (a refined
# copy; the originals stay untouched) puts vertices along them (about a minute).
DEMO_FLAGS_courtyard ?= --quality medium --refine copy --max-vertices 30000 --min-edge 0.03
# Cornell's light is set into the ceiling (the published quad lies in its plane, ours
# 0.5 mm below): its back must not light the ceiling.
DEMO_FLAGS_cornell_box ?= --no-two-sided-emission

demo: venv
	@mkdir -p $(DEMO_OUT)
	@failed=""; \
	for d in $(DEMOS); do \
	  echo "== demo $$d: bake"; \
	  extra=""; [ "$$d" = courtyard ] && extra="$(DEMO_FLAGS_courtyard)"; \
	  [ "$$d" = cornell_box ] && extra="$(DEMO_FLAGS_cornell_box)"; \
	  if $(PY) -m radiosity_addon.cli demo_blend/$$d.blend $(DEMO_FLAGS) $$extra --quiet \
	       --output $(DEMO_OUT)/$${d}_baked.blend --report $(DEMO_OUT)/$$d.json \
	     && echo "== demo $$d: picture" \
	     && $(PY) tools/render_baked.py $(DEMO_OUT)/$${d}_baked.blend $(DEMO_OUT)/$$d.png; \
	  then :; else failed="$$failed $$d"; echo "make demo: $$d FAILED" >&2; fi; \
	done; \
	if [ -n "$$failed" ]; then echo "make demo: FAILED:$$failed" >&2; exit 1; fi; \
	echo "make demo: wrote $(foreach d,$(DEMOS),$(DEMO_OUT)/$(d).png)"

# Refresh the README picture docs/cornell_box.png from a new demo bake.
docs-picture: demo
	@mkdir -p docs
	cp $(DEMO_OUT)/cornell_box.png docs/cornell_box.png
	cp $(DEMO_OUT)/courtyard.png docs/courtyard.png
