site_name: langqd
site_description: Language-grounded generative Quality-Diversity
docs_dir: docs
# The Griffe extension below is build tooling, not a page.
exclude_docs: |
  /_ext/
# Only the built-in theme: no extra dependency beyond mkdocs and mkdocstrings.
theme:
  name: readthedocs

# `mkdocs build --strict` turns every warning into an error; these make broken links warnings.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true
            heading_level: 2

nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - CLI: cli.md
  - Architecture: architecture.md
  - Guides:
      - Semantic maze and simulator: guide/envs.md
      - Generating new mazes: guide/maze-generation.md
      - Quality-Diversity repertoires: guide/qd.md
      - Annotation: guide/annotate.md
      - LLM descriptions: guide/llm.md
      - Grounding prompts (plans, routes): guide/plan.md
      - The transformer policy: guide/model.md
      - Scaling out: guide/scale.md
      - Evaluation: guide/evaluate.md
  - Extending:
      - A new environment: extending/env.md
      - A new QD algorithm: extending/qd_algorithm.md
      - A new LLM backend: extending/llm_backend.md
      - A new planner: extending/planner.md
      - A new judge: extending/judge.md
      - A new generative policy: extending/policy.md
  - File formats: formats.md
  - Benchmarks: benchmarks.md
  - Results: results.md
  - API reference:
      - Overview: api/index.md
      - langqd.envs: api/envs.md
      - langqd.qd: api/qd.md
      - langqd.annotate: api/annotate.md
      - langqd.llm: api/llm.md
      - langqd.plan: api/plan.md
      - langqd.model: api/model.md
      - langqd.evaluate: api/evaluate.md
      - langqd.errors: api/errors.md
