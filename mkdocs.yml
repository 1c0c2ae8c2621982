site_name: mad3pg
site_description: Multi-agent RL for distributed, partially observable target tracking (MAD3PG)
docs_dir: docs
theme:
  name: mkdocs
  navigation_depth: 3
exclude_docs: |
  hooks.py
# serves results/ and benchmarks/results/ pages at the paths docs/*.md link them by
hooks:
  - docs/hooks.py
# a broken link or anchor fails `mkdocs build --strict`
validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
markdown_extensions:
  - toc:
      permalink: true
  - admonition
nav:
  - Home: index.md
  - The environment: environment.md
  - Algorithms: algorithms.md
  - Run folders: run-folders.md
  - Reproducing the paper: reproduce.md
  - Other trainers: trainers.md
  - Grids on a cluster: cluster.md
  - Extending: extending.md
  - API:
      - Environment and graphs: api/environment.md
      - Training: api/training.md
      - Algorithms: api/algorithms.md
  - Results:
      - Reproduction report: ../results/reproduction/report.md
      - DDPG-family settings: ../results/ddpg_settings.md
      - Tuned DDPG family: ../results/ddpg_tuned.md
      - Consensus gains: ../results/consensus_gains.md
      - Linear local laws: ../results/linear_laws.md
      - "Linear local laws answering the contacts": ../results/linear_laws_contacts.md
      - What the margin to the MPC is made of: ../results/information_ceiling.md
      - A message channel one step late: ../results/late_messages.md
      - Exploration noise: ../results/exploration_noise.md
      - Learning at scale: ../results/scaling.md
      - Robustness: ../results/robustness/robustness.md
      - "Benchmarks: env throughput": ../benchmarks/results/env_throughput.md
      - "Benchmarks: training throughput": ../benchmarks/results/train_throughput.md
      - "Benchmarks: scaling": ../benchmarks/results/scaling.md
      - "Benchmarks: a shared machine": ../benchmarks/results/contention.md
      - "Benchmarks: the env's memory": ../benchmarks/results/env_memory.md
      - "Benchmarks: shared learners": ../benchmarks/results/scaling_shared.md
      - "Benchmarks: K-hop critics": ../benchmarks/results/critic_hops.md
      - "Benchmarks: freed memory reused": ../benchmarks/results/freed_memory.md
      - "Benchmarks: whole shared runs": ../benchmarks/results/shared_runs.md
      - Mutation testing: ../benchmarks/results/mutation.md
      - Shared learners at scale: ../results/learning_at_scale.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
