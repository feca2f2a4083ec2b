"""Every training hyperparameter in one place, with the authors' values as defaults where their
code sets one (marmotlab/SIGMA configs.py / worker.py), and YAML loading that rejects unknown
keys naming the file, the key and the allowed ones."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from sigma.device import check_device_spec
from sigma.policy.config import PRESETS, VARIANTS, NetworkConfig, preset
from sigma.yamlconf import build_strict, read_mapping

MOVED_TO_NETWORK = ("obs_radius", "section_weight", "section_in_q", "priority_channel")
"""Keys older recipes had at the top level; they live in `network` now."""


@dataclass(frozen=True)
class TrainConfig:
    # --- network ---
    preset: str = "small"
    """Network size: 'paper' (128 channels, 3 residual blocks, hidden 256) or 'small'."""
    variant: str = "sigma"
    """sigma | dhc | es | wp | fi (the paper's ablations)."""
    network: dict = field(default_factory=dict)
    """Overrides of the preset's `sigma.policy.NetworkConfig`, which is where the network's
    sizes and inputs and its loss weight live, once: `obs_radius`, `section_weight` (Lambda in
    L = L_Q + Lambda * l_sec; authors: 0.001), `section_in_q` (the authors' code's way: l_sec
    inside each agent's Q), `priority_channel` (the env's channel of which agents in view
    outrank this one by PIBT's rule: a symmetry-breaking variant beside the paper's inputs),
    and the sizes. The learner, the actors and the checkpoints read `network_config`."""
    objective: str = "dqn"
    """'dqn': the paper's double DQN (+ the DQfD margin term on labelled transitions).
    'imitation': only the expert's labels train the Q-head, as logits of a cross-entropy
    (behaviour cloning on the expert's episodes, DAgger on the policy's own): no TD term, no
    target network; replay priorities follow the cross-entropy. The section loss is kept."""
    imitation_burn_in: int = 4
    """Imitation trains every labelled step of a replayed sequence up to its sampled step,
    except the first this many of a sequence that does not begin at the episode's start (they
    only warm up the GRU): several labelled steps per encoded sequence instead of one."""
    imitation_ties: bool = False
    """Set-valued labels: the expert also marks the moves as right as its own (PIBT's random
    ties: the same distance to goal into a cell nobody else enters, `PIBT.tied_actions`), and
    the cross-entropy is on the set's probability, -log sum_{a in ties} p(a), so that the
    policy may settle on any one of them instead of learning the expert's coin flips."""
    imitation_blocked_weight: float = 1.0
    """Weight of the cross-entropy at blocked agent-steps (`sigma.grid.blocked`: another agent
    in a cell one step closer to the agent's goal), against 1 elsewhere; the loss is the
    weighted mean. Where the expert yields it is in such a state, and they are few: 10 % of the
    agent-steps at 16 agents on 40 x 40, 21 % at 32, in greedy rollouts of the ties-stage policy
    (`benchmarks/label_agreement.py`)."""
    imitation_outranked_weight: float = 1.0
    """A further factor on the blocked weight where every agent blocking this one is ahead of it
    in PIBT's order (`sigma.grid.outranked`, read from the priority channel): the states where
    the priority rule says "do not push" and all it needs is in view. The ties-stage policy
    (shipped until 2026-12-21) agreed with PIBT's yield there on 58 % of such head-on standoffs
    at 32 agents and 46 % at 64. Needs `network.priority_channel`."""

    # --- DQN ---
    gamma: float = 0.99
    n_step: int = 2
    """n-step returns (authors: forward_steps = 2)."""
    seq_len: int = 16
    """Length of the replayed sequences the GRU runs over before the trained step."""
    batch_size: int = 64
    """Sequences per update (authors: 192 on a GPU)."""
    lr: float = 1e-4
    lr_milestones: tuple[int, ...] = (200_000, 400_000)
    """Updates at which the learning rate halves (authors' MultiStepLR)."""
    grad_clip: float = 40.0
    target_update_every: int = 2000
    """Learner updates between target-network copies (authors: 2000)."""
    huber_kappa: float = 1.0
    burn_in_no_grad: bool = False
    """True: the steps of a sequence before its trained step only warm up the GRU and their
    encoder gets no gradient (R2D2's burn-in); the backward pass then covers the last steps."""
    train_precision: str = "float32"
    """'bfloat16': the learner's convolutional encoder runs in bfloat16 autocast (AMX /
    AVX-512 BF16 CPUs); parameters, GRU, attention and the loss stay float32. 'auto':
    bfloat16 where the CPU has it natively, else float32 (`sigma.train.learner.uses_bf16`)."""
    device: str = field(default="auto", compare=False)
    """Where the learner's network trains: auto (a GPU where torch sees one, else the CPU),
    cpu, cuda or cuda:N (`sigma.device`); actors play on the CPU. Not part of the recipe's
    identity: a run resumes on another machine's device."""
    train_all_agents: bool = False
    """False: each replayed sequence trains its focus agent only, as DHC and SIGMA do. True:
    every real agent at the sequence's trained step adds its TD (and demonstration) term,
    which costs almost nothing more and gives the learner several times the targets per
    update (a CPU recipe's choice)."""

    # --- replay ---
    replay_transitions: int = 200_000
    """Capacity in agent-transitions (one agent, one step)."""
    learning_starts: int = 5_000
    """Transitions in replay before the first update (authors: 50000)."""
    priority_alpha: float = 0.6
    priority_beta: float = 0.4
    priority_eps: float = 1e-4

    # --- actors ---
    num_actors: int = 2
    """Exploring actors (authors: 20 on a cluster)."""
    epsilon_base: float = 0.4
    epsilon_alpha: float = 7.0
    """Ape-X: actor i of N explores with epsilon_base ** (1 + epsilon_alpha * i / (N - 1))."""
    explore_all_agents: bool = False
    """False: only agent 0 of an episode explores, as the authors' actors do."""
    actor_sync_every: int = 400
    """Env steps between an actor's weight refreshes (authors: 400)."""
    max_episode_steps: int = 256
    """Step limit of training episodes."""

    # --- demonstrations (DQfD, off in the paper's recipe) ---
    demo_actors: int = 0
    """Actors that play the PIBT expert instead of the policy; their episodes are marked."""
    demo_margin: float = 0.8
    demo_weight: float = 1.0
    """Weight of the large-margin term on demonstrated actions (Hester et al. 2018)."""
    demo_settings: tuple[tuple[int, int], ...] = ()
    """(agents, map size) settings the expert actors play, drawn uniformly; empty: the
    curriculum's unlocked settings, like the exploring actors."""
    dagger_actors: int = 0
    """Actors that play the policy on `demo_settings` (or the curriculum's settings) and label
    every visited state with the PIBT expert's action (DAgger, Ross et al. 2011): the
    large-margin term then pulls the policy towards the expert on its own states, the TD
    term learns from the actions it took. Their episodes do not count for the curriculum."""
    dagger_epsilon: float = 0.0
    """Exploration of the DAgger actors (every agent)."""
    dagger_expert: str = "pibt"
    """Who labels the DAgger actors' states: 'pibt' (its next move, its priorities carried
    through the episode) or 'lacam' (the first move of LaCAM's plan from the agents' current
    cells to their goals, planned anew at every step: a whole conflict-free solution's move,
    which differs from PIBT's at about half of PIBT's yields in crowds, RESULTS.md "Where it
    flattened"). LaCAM's labels are single moves (no tied set); where LaCAM finds no plan in
    `LACAM_LABEL_TIME_LIMIT` the step keeps PIBT's label."""
    pretrain_updates: int = 0
    """DQfD's pre-training phase: this many updates on expert episodes alone before any
    actor plays (0: none)."""
    pretrain_episodes: int = 200
    """Expert episodes played for the pre-training replay."""
    pretrain_settings: tuple[tuple[int, int], ...] = ()
    """(agents, map size) settings of the pre-training episodes, cycled through; empty: the
    curriculum's first setting."""

    # --- offline expert data (issue 43) ---
    expert_data: str = ""
    """A folder of expert-solution shards (`sigma.train.solutions`: whole LaCAM solutions
    followed along, and the DDG loop's delta windows, `sigma.train.delta`). When set, the
    learner trains on it offline (`sigma.train.offline`, objective 'imitation'): no actor
    plays, the replay holds shards of the folder and takes in new ones as generators write
    them; every agent-step of the data is sampled alike (a sequence's chance is its steps'
    share, each trains every agent in it)."""
    expert_delta_share: float = 0.25
    """The share of each batch drawn from the folder's delta shards while it has some
    (MAPF-GPT-DDG: at most a quarter); the rest from whole solutions."""
    data_reload_every: int = 50
    """Updates between loads of one more shard into the replay (a new one where the generators
    wrote one, else the one loaded longest ago), the oldest evicted: the replay moves through
    a folder larger than itself."""

    # --- curriculum (authors: start at 3 agents on 10 x 10, up to 5 agents on 40 x 40) ---
    start_agents: int = 3
    start_size: int = 10
    max_agents: int = 5
    max_size: int = 40
    size_step: int = 5
    pass_rate: float = 0.9
    pass_window: int = 200
    """Episodes of a setting that count towards its pass rate."""
    map_kind: str = "room"
    """'room' (SIGMA trains on room maps) or 'random' (DHC)."""

    # --- run ---
    init_policy: str = ""
    """A SigmaPolicy checkpoint whose weights start a new run (learner and target network;
    the optimizer, replay and curriculum start fresh); its network config must be the
    recipe's. Ignored on --resume. Empty: random initial weights."""
    total_updates: int = 100_000
    seed: int = 0
    log_every_s: float = 10.0
    checkpoint_every: int = 1000
    snapshot_every: int = 0
    """Also keep OUT/snapshots/policy-<updates>.pt every this many updates, for learning curves
    (0: never)."""
    eval_every: int = 2000
    eval_episodes: int = 20
    eval_setting: tuple[int, int] = (4, 10)
    """(agents, map size) of the periodic greedy evaluation."""
    threads_per_process: int = 1

    extra: dict = field(default_factory=dict, compare=False)
    """Free-form notes carried into checkpoints (e.g. which recipe this is)."""

    def __post_init__(self) -> None:
        checks = [
            (self.preset in PRESETS, "preset", sorted(PRESETS)),
            (self.variant in VARIANTS, "variant", sorted(VARIANTS)),
            (self.map_kind in ("room", "random"), "map_kind", ["room", "random"]),
            (self.train_precision in ("float32", "bfloat16", "auto"), "train_precision",
             ["auto", "bfloat16", "float32"]),
            (self.objective in ("dqn", "imitation"), "objective", ["dqn", "imitation"]),
            (self.dagger_expert in ("pibt", "lacam"), "dagger_expert", ["lacam", "pibt"]),
        ]
        check_device_spec(self.device)
        for ok, key, allowed in checks:
            if not ok:
                raise ValueError(f"{key} = {getattr(self, key)!r}: allowed {allowed}")
        if not isinstance(self.network, dict):
            raise ValueError(f"network must be a mapping of NetworkConfig fields, got "
                             f"{self.network!r}")
        if "variant" in self.network:
            raise ValueError("network: variant is the recipe's own key (variant: ...), not an "
                             "override")
        self.network_config  # noqa: B018 - refuses unknown or bad network keys now
        positive = ("n_step", "seq_len", "batch_size", "target_update_every", "replay_transitions",
                    "max_episode_steps", "start_agents", "start_size", "max_agents", "max_size",
                    "pass_window", "total_updates", "threads_per_process", "size_step",
                    "checkpoint_every", "eval_every", "eval_episodes")
        for key in positive:
            if getattr(self, key) < 1:
                raise ValueError(f"{key} = {getattr(self, key)}: must be >= 1")
        if self.snapshot_every < 0:
            raise ValueError(f"snapshot_every = {self.snapshot_every}: must be >= 0 (0: never)")
        if min(self.num_actors, self.demo_actors, self.dagger_actors) < 0:
            raise ValueError("num_actors, demo_actors and dagger_actors must be >= 0")
        actors = self.num_actors + self.demo_actors + self.dagger_actors
        if self.expert_data:
            if self.objective != "imitation" or actors:
                raise ValueError(f"expert_data = {self.expert_data!r} trains objective "
                                 "'imitation' offline, with no actors: it needs objective: "
                                 "imitation and num_actors, demo_actors, dagger_actors 0 "
                                 f"(objective = {self.objective!r}, {actors} actors)")
            if not 0 <= self.expert_delta_share < 1:
                raise ValueError(f"expert_delta_share = {self.expert_delta_share}: must be in "
                                 "[0, 1)")
            if self.data_reload_every < 1:
                raise ValueError(f"data_reload_every = {self.data_reload_every}: must be >= 1")
        elif actors < 1:
            raise ValueError("num_actors + demo_actors + dagger_actors must be >= 1")
        if self.dagger_expert != "pibt" and not self.dagger_actors:
            raise ValueError(f"dagger_expert = {self.dagger_expert!r} labels the DAgger actors' "
                             "states, and the recipe has none (dagger_actors: 0)")
        if not 0 <= self.dagger_epsilon <= 1:
            raise ValueError(f"dagger_epsilon = {self.dagger_epsilon}: must be in [0, 1]")
        for setting in self.pretrain_settings + self.demo_settings:
            if len(setting) != 2 or not 1 <= setting[0] <= self.max_agents or setting[1] < 4:
                raise ValueError(f"pretrain/demo_settings: {list(setting)} is not [agents, size] "
                                 f"with 1 <= agents <= max_agents ({self.max_agents}), size >= 4")
        if self.pretrain_updates < 0 or self.pretrain_episodes < 1:
            raise ValueError("pretrain_updates must be >= 0 and pretrain_episodes >= 1")
        if self.imitation_burn_in < 0:
            raise ValueError(f"imitation_burn_in = {self.imitation_burn_in}: must be >= 0")
        if self.objective == "imitation" and not self.expert_data and (self.num_actors or not (
                self.demo_actors or self.dagger_actors)):
            raise ValueError("objective 'imitation' learns from expert labels only: it needs "
                             "demo_actors or dagger_actors and no exploring actors "
                             "(num_actors: 0), whose episodes carry no labels")
        if not self.imitation_blocked_weight > 0:
            raise ValueError(f"imitation_blocked_weight = {self.imitation_blocked_weight}: "
                             "must be > 0")
        if self.imitation_blocked_weight != 1 and self.objective != "imitation":
            raise ValueError("imitation_blocked_weight is a weight of objective 'imitation' "
                             f"(objective = {self.objective!r})")
        if not self.imitation_outranked_weight > 0:
            raise ValueError(f"imitation_outranked_weight = {self.imitation_outranked_weight}: "
                             "must be > 0")
        if self.imitation_outranked_weight != 1 and (
                self.objective != "imitation" or not self.network_config.priority_channel):
            raise ValueError("imitation_outranked_weight reads the priority channel: it needs "
                             "objective 'imitation' and network.priority_channel: true "
                             f"(objective = {self.objective!r}, priority_channel = "
                             f"{self.network_config.priority_channel})")
        if self.imitation_ties and self.objective != "imitation":
            raise ValueError("imitation_ties: true is a loss of objective 'imitation' "
                             f"(objective = {self.objective!r})")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma = {self.gamma}: must be in (0, 1]")

    @property
    def network_config(self) -> NetworkConfig:
        """The preset's network with this recipe's `network` overrides."""
        return NetworkConfig.from_dict({**preset(self.preset, self.variant).to_dict(),
                                        **self.network}, where="network")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "config") -> TrainConfig:
        moved = sorted(set(data) & set(MOVED_TO_NETWORK))
        if moved:
            raise ValueError(f"{where}: {', '.join(moved)} moved under network: (the network "
                             f"config holds them, once): write network: "
                             f"{{{', '.join(f'{k}: {data[k]!r}' for k in moved)}}}")
        def convert(key: str, value):
            default = getattr(cls, key, None)
            if key in ("pretrain_settings", "demo_settings") and isinstance(value, list):
                return tuple(tuple(v) if isinstance(v, list) else v for v in value)
            return tuple(value) if isinstance(default, tuple) and isinstance(value, list) else value

        return build_strict(cls, data, where, convert)

    @classmethod
    def from_yaml(cls, path: str | Path) -> TrainConfig:
        return cls.from_dict(read_mapping(path, "config"), where=str(path))
