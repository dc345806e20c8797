# The documentation site: `make docs` builds it with `mkdocs build --strict` into site/ (offline: no web fonts,
# no plugins that fetch anything). The CLI reference (docs/cli.md) is generated from the click commands.
site_name: occlusar
site_description: Offline CPU pipeline that puts virtual objects inside real footage, hidden where real things stand in front
docs_dir: docs
site_dir: site
use_directory_urls: false  # the built site works opened from disk (site/index.html)
validation:
  anchors: warn  # a link to a missing #heading fails the --strict build too

theme:
  name: material
  font: false  # no Google Fonts: the build and the pages need no network
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy

extra_css:
  - stylesheets/extra.css

plugins:
  - search

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - mkdocs-click
  - pymdownx.snippets:  # docs/changelog.md includes CHANGELOG.md (paths from the repository root)
      base_path: ["."]
      check_paths: true

nav:
  - Home: index.md
  - Install: install.md
  - Guide:
      - Your own photos: photos.md
      - One video in: video-input.md
      - Placing objects: placement.md
      - Composite and tracking: tracking.md
      - Moving occluders: moving-occluders.md
      - Light and shadows: light.md
      - The studio: studio.md
      - A mesh alone: mesh-alone.md
      - RGB-D sequences: rgbd.md
      - Blender, Nuke, glTF: export.md
  - Reference:
      - CLI reference: cli.md
      - Conventions: conventions.md
      - Reliability: reliability.md
  - Developers:
      - Architecture: architecture.md
      - The composite package: composite.md
  - Measurements:
      - Benchmarks: benchmarks.md
      - Scaling: scaling.md
      - Dense reconstruction: dense.md
      - Design notes: design-notes.md
  - Changelog: changelog.md
