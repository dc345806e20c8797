# occlusar — make setup | make test | make demo | make bench
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
APT_PACKAGES := libusb-1.0-0 libegl1 libegl-mesa0 libgl1 libgles2 libgomp1
export PYOPENGL_PLATFORM := egl

.PHONY: setup system-deps setup-blender setup-browser venv test test-fast demo demo-video bench fuzz docs lint clean

setup: system-deps $(VENV)/.installed

# Installs the Debian libraries open3d and offscreen EGL rendering need, only when missing.
system-deps:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

# Blender, for the export round trip (tests/export/test_blender_roundtrip.py; skipped without it), only when
# missing: Debian 12's blender 3.4 pulls 194 packages, 217 MB to download, 750 MB installed. CI (.ci/run) runs it.
setup-blender:
	@command -v blender >/dev/null || { echo "installing blender"; SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq blender; }

# Chromium, for the studio's browser tests (tests/studio; skipped without it), only when missing: Debian's package,
# run headless with software WebGL and driven by Playwright (whose own browser download cannot work offline).
# CI (.ci/run) runs it.
setup-browser:
	@command -v chromium >/dev/null || { echo "installing chromium"; SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq chromium; }

$(VENV)/.installed: pyproject.toml
	@test -x $(PY) || python3.11 -m venv $(VENV) 2>/dev/null || python3 -m venv $(VENV) || { \
	  echo "python venv support missing: installing python3-venv"; rm -rf $(VENV); \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq python3-venv && python3 -m venv $(VENV); }
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	$(PY) -m occlusar.mesh.texture  # fills numba's cache: a first reconstruct's texture stage need not compile (~12 CPU-s)
	@touch $@

test: setup
	$(PY) -m pytest -q --durations=25 tests  # the 25 slowest tests are listed: the suite must stay within CI's time

test-fast: setup
	$(PY) -m pytest -q -m "not slow" tests

# The bundled sample (data/sample_scene, synthetic) as a user's own photos and video: no ground truth goes in.
# reconstruct: upright metric scene frame from the printed 15 cm marker on the floor. composite: each object stands
# on the floor point under a pixel of photo_015.jpg (--at; the sample's OBJs are z-up metres, modelled where they
# stand: --obj-up z --anchor base), the video's focal length fitted on its first frames (another camera than the
# photos'). Only the final score reads the truth.
SAMPLE := data/sample_scene
DEMO_WS := demo_workspace
demo: setup
	$(VENV)/bin/occlusar reconstruct $(SAMPLE)/photos -w $(DEMO_WS) --marker-size 0.15
	$(VENV)/bin/occlusar composite $(SAMPLE)/video.mp4 -w $(DEMO_WS) \
	  --virtual $(SAMPLE)/virtual/object_behind.obj --at photo_015.jpg:303,250 \
	  --virtual $(SAMPLE)/virtual/object_front.obj --at photo_015.jpg:342,373 \
	  --obj-up z --anchor base --preview $(DEMO_WS)/preview.png
	$(VENV)/bin/occlusar composite $(SAMPLE)/video.mp4 -w $(DEMO_WS) \
	  --virtual $(SAMPLE)/virtual/object_behind.obj --at photo_015.jpg:303,250 \
	  --virtual $(SAMPLE)/virtual/object_front.obj --at photo_015.jpg:342,373 \
	  --obj-up z --anchor base --estimate-focal \
	  -o $(DEMO_WS)/composite.mp4 --masks $(DEMO_WS)/masks --poses $(DEMO_WS)/poses.txt --compare $(DEMO_WS)/compare.mp4
	$(PY) benchmarks/score_masks.py $(DEMO_WS)/masks $(SAMPLE)/truth/masks
	@echo "demo result: $(DEMO_WS)/composite.mp4 (without | with occlusion: $(DEMO_WS)/compare.mp4; placement check: $(DEMO_WS)/preview.png; mesh: $(DEMO_WS)/mesh/scene.obj)"

# The same composite from the video alone (docs/video-input.md): reconstruct data/sample_scene/video.mp4 (its
# keyframes become the photos), then composite that same video (keyframes posed by the reconstruction, the frames
# between tracked, its own camera). The objects stand on the floor points of `demo`'s photo_015.jpg pixels, given
# as pixels of the keyframes that see them (found once with benchmarks/video_input.py at data/sample_scene
# WS photo_015.jpg:303,250 and :342,373). Only the final score reads the truth.
DEMO_VIDEO_WS := demo_video_workspace
demo-video: setup
	$(VENV)/bin/occlusar reconstruct $(SAMPLE)/video.mp4 -w $(DEMO_VIDEO_WS) --marker-size 0.15
	$(VENV)/bin/occlusar composite $(SAMPLE)/video.mp4 -w $(DEMO_VIDEO_WS) \
	  --virtual $(SAMPLE)/virtual/object_behind.obj --at frame_000038.jpg:253.2,254.8 \
	  --virtual $(SAMPLE)/virtual/object_front.obj --at frame_000032.jpg:339.0,383.9 \
	  --obj-up z --anchor base \
	  -o $(DEMO_VIDEO_WS)/composite.mp4 --masks $(DEMO_VIDEO_WS)/masks --poses $(DEMO_VIDEO_WS)/poses.txt
	$(PY) benchmarks/score_masks.py $(DEMO_VIDEO_WS)/masks $(SAMPLE)/truth/masks

bench: setup
	$(PY) -m occlusar.bench.run --out bench_results
	$(MAKE) fuzz

# The parser fuzz suite (tests/fuzz) as a longer campaign: FUZZ_EXAMPLES random cases per parser test
# (CI runs a fixed, derandomized few hundred each).
FUZZ_EXAMPLES ?= 5000
fuzz: setup
	OCCLUSAR_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(PY) -m pytest -q -p no:cacheprovider tests/fuzz

# The documentation site (mkdocs.yml; docs/cli.md is generated from the click commands) -> site/index.html.
# --strict: a broken link, a missing nav page or a warning fails the build. Offline: no web fonts, no plugins.
docs: setup
	$(VENV)/bin/mkdocs build --strict --site-dir site

# ruff, configured in pyproject.toml: the lint rules and the formatter's layout (ruff format . applies it)
lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

clean:
	rm -rf $(DEMO_WS) bench_results
