"""The scripts' command line, written once.

tyro parses the flags of a script's ``Args``; old flag names still parse (hidden from
``--help``, each with a note); every flag is checked before anything is written; and bad input
is one line on stderr, ``error: <problem and fix>``, with exit status 2 and no run folder.

A script hands :func:`run` its ``main``, its ``Args`` class and its ``validate``
(``cleanrl_cbd.utils.checks``), which checks the flags every script shares
(:func:`check_run_flags`: seed, output folder, the packages a run needs, ...), the script's own
flags, its env (made once and closed, for its spaces) and any model file, and raises
``ValueError``, ``TypeError`` or :class:`MissingPackage`. Before it, :func:`run` takes the flags
that ``--resume`` does not give from the checkpoint, and ``--eval-only``'s env from the model
file; after it, a resumed run's flags are matched against the checkpoint's.

Example:
    >>> rename_deprecated(["--warmup", "64", "--seed=1"], "cbd_ppo_atari")[0]
    ['--cbd-warmup', '64', '--seed=1']
    >>> parse_env_kwargs('{"continuous": false}')
    {'continuous': False}
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import json
import math
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, NoReturn

import gymnasium as gym

from cleanrl_cbd.utils import checkpoint, models, runlog
from cleanrl_cbd.utils.renamed import NOT_HERE, as_flag, old_flags, rename_config

if TYPE_CHECKING:
    from cbd_wrappers.pair_rows import PendingPairs
    from cbd_wrappers.store import BeliefStore

# The largest --seed: derived seeds (eval envs at seed + 100_000, env i at seed + i) must stay
# below numpy's 2**32 limit.
MAX_SEED = 2**31 - 1
# An importable module -> the cbd-rl extra that installs it.
EXTRAS = {
    "tyro": "scripts",
    "tensorboard": "scripts",
    "tqdm": "scripts",
    "moviepy": "scripts",
    "ale_py": "atari",
    "cv2": "box2d",
    "Box2D": "box2d",
    "mujoco": "mujoco",
    "wandb": "wandb",
    "stable_baselines3": "sb3",
    "metadrive": "metadrive",
}
# Words of a Gymnasium ``DependencyNotInstalled`` message -> the module it lacks.
_DEPENDENCY_WORDS = (
    ("mujoco", "mujoco"),
    ("box2d", "Box2D"),
    ("opencv", "cv2"),
    ("moviepy", "moviepy"),
)
# BeliefStore.check_settings' setting -> the field that holds it in a script's Args.
STORE_FIELDS = {
    "n_categories": "n_categories",
    "warmup": "cbd_warmup",
    "refit_every": "cbd_refit_every",
    "alpha0": "cbd_alpha0",
    "decay": "cbd_decay",
    "prior_var": "cbd_prior_var",
    "var_floor": "cbd_var_floor",
    "prior_count": "cbd_prior_count",
    "ablation": "cbd_ablation",
    "belief_credit": "belief_credit",
    "credit_horizon": "credit_horizon",
    "credit_rate": "credit_rate",
    "credit_temperature": "credit_temperature",
    "credit_max_weight": "credit_max_weight",
}
# The discount of outcome crediting's returns is the script's own --gamma.
_CREDIT_GAMMA_FIELD = "gamma"


@dataclass
class RunArgs:
    """The flags every script shares and that are not the algorithm: seeding, device, logging,
    output, the env's keyword arguments, checkpoints and evaluation of a saved model. A script's
    Args subclasses it (tyro lists these first).

    Example:
        >>> RunArgs().threads
        1
    """

    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, cuDNN runs deterministically (torch.backends.cudnn.deterministic)"""
    cuda: bool = True
    """if toggled, cuda will be used when available"""
    threads: int = 1
    """torch intra-op threads (0: one per core); one keeps a run at speed beside other runs"""
    track: bool = False
    """if toggled, track the run with Weights and Biases (pip install "cbd-rl[wandb]")"""
    wandb_project_name: str = "cbd-rl"
    """the wandb project's name"""
    wandb_entity: str | None = None
    """the entity (team) of the wandb project"""
    capture_video: bool = False
    """whether to record videos of the agent (first env) into <run>/videos"""
    save_model: bool = False
    """whether to save model.pt (network weights) and beliefs.npz into the run folder"""
    output_dir: str = "runs"
    """the folder that holds the run folders"""
    run_name: str | None = None
    """the run folder's name (None: <env>__<variant>__<seed>__<time>)"""
    env_kwargs: str = "{}"
    """JSON object of keyword arguments for gym.make (training, evaluation and video envs)"""
    progress: bool = True
    """show a progress bar on a terminal, or plain progress lines when stdout is not one"""
    log_progress_every: int = 0
    """env steps between the plain progress lines (0: every 10% of the run)"""
    checkpoint_every: int = 0
    """env steps between checkpoints into <run>/checkpoints (0: none); see --resume"""
    resume: str | None = None
    """a run folder to continue from its last checkpoint, with the flags it was started with"""
    eval_only: bool = False
    """only evaluate the model of --load-model, on the env it was trained on, and exit"""
    load_model: str | None = None
    """a model.pt for --eval-only (the beliefs.npz beside it is read too)"""


@dataclass
class AblationArgs:
    """The ablations of the fair trial (benchmarks/PROTOCOL.md), for scripts with a store."""

    cbd_ablation: Literal["none", "uniform-prior", "shuffled-categories"] = "none"
    """ablation of CBD: uniform priors, or a random category for each observation"""


@dataclass
class BeliefArgs:
    """How the store credits executed pairs and how eq. 7 weighs its beliefs, beyond the paper
    (its Alg. 1 l. 11 and §7), for every script with a store. The defaults are the paper's.
    Each knob of an option is refused without its option (``--credit-horizon 10`` needs
    ``--belief-credit outcome``); with ``--no-cbd`` they are checked and unused, like the other
    store flags.

    Example:
        >>> BeliefArgs().belief_credit, BeliefArgs().fusion
        ('frequency', 'fixed')
    """

    belief_credit: Literal["frequency", "outcome"] = "frequency"
    """credit each executed pair once (frequency), or by its discounted return against its
    category's running baseline (outcome: the belief says what did better than usual)"""
    credit_horizon: int = 100
    """outcome crediting: the return's horizon H in steps (a pair waits for H rewards)"""
    credit_temperature: float = 1.0
    """outcome crediting: τ of the weight exp(normalised advantage / τ) (inf: every weight 1)"""
    credit_rate: float = 0.01
    """outcome crediting: the rate of each category's running return baseline, in (0, 1]"""
    credit_max_weight: float = 20.0
    """outcome crediting: the largest weight of one pair (>= 1)"""
    fusion: Literal["fixed", "evidence"] = "fixed"
    """eq. 7's β: β_t itself (fixed), or per category β_k = β_t·n_k/(n_k + n₀) (evidence)"""
    fusion_n0: float = 10.0
    """evidence fusion: n₀, the evidence (pairs) at which a category gets half of β_t"""


class MissingPackage(ImportError):
    """An optional package that a run needs is not installed; the message names the extra."""


# ---------------------------------------------------------------- flags


def flag(name: str) -> str:
    """``batch_size`` -> ``--batch-size``: the name a user typed."""
    return as_flag(name)


def require_positive(args: Any, *names: str) -> None:
    """Each named field must be >= 1 (counts, sizes, frequencies)."""
    for name in names:
        value = getattr(args, name)
        if value < 1:
            raise ValueError(f"{flag(name)} must be >= 1, got {value}")


def require_non_negative(args: Any, *names: str) -> None:
    """Each named field must be >= 0."""
    for name in names:
        value = getattr(args, name)
        if value < 0:
            raise ValueError(f"{flag(name)} must be >= 0, got {value}")


def require_above_zero(args: Any, *names: str) -> None:
    """Each named field must be a finite number > 0 (rates, coefficients, norms)."""
    for name in names:
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{flag(name)} must be > 0, got {value}")


def require_unit(args: Any, *names: str, open_left: bool = False) -> None:
    """Each named field must lie in [0, 1] (or (0, 1] with ``open_left``)."""
    for name in names:
        value = getattr(args, name)
        low_ok = value > 0.0 if open_left else value >= 0.0
        if not (low_ok and value <= 1.0):
            interval = "(0, 1]" if open_left else "[0, 1]"
            raise ValueError(f"{flag(name)} must be in {interval}, got {value}")


def parse_env_kwargs(text: str) -> dict[str, Any]:
    """``--env-kwargs`` (a JSON object) -> keyword arguments for ``gym.make``.

    Example:
        >>> parse_env_kwargs("{}")
        {}
    """
    try:
        kwargs = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"--env-kwargs must be a JSON object such as '{{\"continuous\": false}}', got "
            f"{text!r} ({exc})"
        ) from None
    if not isinstance(kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {type(kwargs).__name__}")
    if "render_mode" in kwargs:
        raise ValueError("--env-kwargs must not set render_mode (--capture-video sets it)")
    return kwargs


# ---------------------------------------------------------------- the belief store's flags


def store_settings(args: Any) -> dict[str, Any]:
    """The ``BeliefStore`` keyword arguments that ``args`` has flags for (``--n-categories``,
    ``--cbd-warmup``, ...); the store's defaults stand for the others. Outcome crediting
    discounts with the script's ``--gamma``."""
    settings = {
        key: getattr(args, name) for key, name in STORE_FIELDS.items() if hasattr(args, name)
    }
    if settings.get("belief_credit") == "outcome":
        settings["credit_gamma"] = getattr(args, _CREDIT_GAMMA_FIELD)
    return settings


def make_store(
    args: Any, envs: gym.vector.VectorEnv, seed: int | None = None, **kwargs: Any
) -> tuple[BeliefStore, PendingPairs]:
    """The run's belief store, from the spaces of ``envs`` and the store flags (seeded with
    ``seed``, by default ``--seed``; ``kwargs`` such as ``featurizer`` go to the store), and the
    executed pairs that wait to be credited to it, ``--cbd-flush-every`` at a time.

    A script categorises each observation once, ``z, k = store.encode(obs)``, acts, and hands the
    pair to ``pairs``: ``pairs.observe(z, k)`` before the env steps, ``pairs.act(actions)`` after.
    """
    from cbd_wrappers.pair_rows import PendingPairs
    from cbd_wrappers.store import BeliefStore

    spaces = (envs.single_observation_space, envs.single_action_space)
    seed = args.seed if seed is None else seed
    store = BeliefStore(*spaces, seed=seed, **store_settings(args), **kwargs)
    return store, PendingPairs(store, args.cbd_flush_every, width=envs.num_envs)


def check_store_flags(args: Any) -> None:
    """The store flags, through the store's own rules (``BeliefStore.check_settings``), with
    messages that name the flags."""
    from cbd_wrappers.store import BeliefStore

    settings = {"alpha0": 1.0, **store_settings(args)}  # alpha0: Gaussian beliefs have none
    require_positive(args, "cbd_flush_every")
    names = {k: flag(v) for k, v in STORE_FIELDS.items()}
    names["credit_gamma"] = flag(_CREDIT_GAMMA_FIELD)
    BeliefStore.check_settings(**settings, names=names)
    check_fusion_flags(args)


def check_fusion_flags(args: Any) -> None:
    """``--fusion`` and ``--fusion-n0`` (and cbd_sac's ``--gaussian-blend``), if ``args`` has
    them: n₀ finite and > 0, and left at its default unless ``--fusion evidence``."""
    from cbd_wrappers.preference import EVIDENCE_N0, FUSIONS, GAUSSIAN_BLENDS

    if not hasattr(args, "fusion"):
        return
    if args.fusion not in FUSIONS:
        raise ValueError(f"--fusion must be one of {', '.join(FUSIONS)}, got {args.fusion!r}")
    n0 = args.fusion_n0
    if not (math.isfinite(n0) and n0 > 0):
        raise ValueError(f"--fusion-n0 must be a finite number > 0, got {n0}")
    if args.fusion == "fixed" and n0 != EVIDENCE_N0:
        raise ValueError(
            "--fusion-n0 applies to evidence fusion only: add --fusion evidence, or leave "
            "--fusion-n0 out"
        )
    blend = getattr(args, "gaussian_blend", "moment")
    if blend not in GAUSSIAN_BLENDS:
        choices = ", ".join(GAUSSIAN_BLENDS)
        raise ValueError(f"--gaussian-blend must be one of {choices}, got {blend!r}")


# ---------------------------------------------------------------- packages


def missing_package(module: str, what: str) -> MissingPackage:
    """``what needs <module>: pip install "cbd-rl[<extra>]"``."""
    extra = EXTRAS.get(module)
    fix = f'pip install "cbd-rl[{extra}]"' if extra else f"pip install {module}"
    return MissingPackage(f"{what} needs {module}: {fix}")


def require_package(module: str, what: str) -> None:
    """Raise :class:`MissingPackage` unless ``module`` can be imported (it is not imported)."""
    if module in sys.modules:  # imported already, or blocked (None)
        if sys.modules[module] is None:
            raise missing_package(module, what)
    elif importlib.util.find_spec(module) is None:
        raise missing_package(module, what)


def import_package(module: str, what: str) -> Any:
    """``import module``, or :class:`MissingPackage` that names the extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise missing_package(module, what) from None


def import_ale() -> Any:
    """``ale_py`` with its ``ALE/<Game>-v5`` ids registered, or a clear :class:`MissingPackage`."""
    ale_py = import_package("ale_py", "an Atari env")
    gym.register_envs(ale_py)
    return ale_py


def explain_import_error(exc: BaseException, what: str) -> str:
    """One line for a failed import or a Gymnasium ``DependencyNotInstalled``."""
    if isinstance(exc, MissingPackage):
        return str(exc)
    name = getattr(exc, "name", None)
    if isinstance(name, str) and name.split(".")[0] in EXTRAS:
        return str(missing_package(name.split(".")[0], what))
    text = str(exc).lower()
    for word, module in _DEPENDENCY_WORDS:
        if word in text:
            return str(missing_package(module, what))
    return f"{what}: {one_line(exc)}"


# ---------------------------------------------------------------- envs and folders


def check_env_id(env_id: str) -> None:
    """An unknown id is a one-line error that names the id, before anything is built."""
    try:
        gym.spec(env_id)
    except gym.error.Error as exc:
        raise ValueError(f"unknown --env-id {env_id!r}: {exc}") from None


def env_spaces(make: Callable[[], gym.Env], env_id: str) -> tuple[gym.Space, gym.Space]:
    """The (observation, action) spaces of one env made by ``make`` (closed again): the spaces
    the script will see, checked before anything is written."""
    check_env_id(env_id)
    try:
        env = make()
    except (ImportError, gym.error.DependencyNotInstalled) as exc:
        raise MissingPackage(explain_import_error(exc, env_id)) from None
    except TypeError as exc:  # gym.make's keyword arguments: usually --env-kwargs
        raise TypeError(f"cannot make {env_id} (check --env-kwargs): {exc}") from None
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def check_output_dir(path: str) -> None:
    """``path`` can be created as a folder: its first existing ancestor is a writable folder.

    The ancestor is tried with a temporary folder, removed at once, so that file systems that
    refuse folders whatever their permissions say (``/proc``, read-only mounts) are caught too.
    """
    parent = os.path.abspath(path)
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ValueError(
            f"cannot create the run folder under {path!r}: {parent!r} is a file, not a folder "
            "(choose another --output-dir)"
        )
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(
            f"cannot create the run folder under {path!r}: {parent!r} is not writable "
            "(choose another --output-dir)"
        )
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".cbd-rl-check-", dir=parent))
    except OSError as exc:
        raise ValueError(
            f"cannot create the run folder under {path!r}: {parent!r} refuses new folders "
            f"({exc.strerror}; choose another --output-dir)"
        ) from None


def check_run_flags(args: Any) -> None:
    """The flags every script shares: seed, threads, checkpoints, progress lines, ``--track``,
    ``--eval-only`` and the output folder."""
    if not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"--seed must be in [0, 2**31), got {args.seed}")
    require_non_negative(args, "threads", "checkpoint_every", "log_progress_every")
    parse_env_kwargs(args.env_kwargs)
    if args.eval_only and args.resume:
        raise ValueError("--eval-only and --resume exclude each other")
    if args.eval_only and not args.load_model:
        raise ValueError("--eval-only needs --load-model PATH")
    if args.eval_only and getattr(args, "eval_episodes", 1) < 1:
        raise ValueError(f"--eval-only needs --eval-episodes >= 1, got {args.eval_episodes}")
    if args.load_model and not args.eval_only:
        raise ValueError("--load-model is read by --eval-only only (training starts from scratch)")
    if args.track:
        try:
            import wandb  # noqa: F401 (only whether it imports)
        except ImportError:
            raise MissingPackage('--track needs wandb: pip install "cbd-rl[wandb]"') from None
    require_package("tensorboard", "the run's TensorBoard log")
    if args.progress and sys.stdout.isatty():
        require_package("tqdm", "the progress bar (or --no-progress)")
    if args.capture_video:
        require_package("moviepy", "--capture-video")
    if not args.resume:
        check_output_dir(args.output_dir)


# ---------------------------------------------------------------- parsing


def rename_deprecated(argv: Sequence[str], script: str) -> tuple[list[str], list[str]]:
    """``argv`` with the old flag names of ``script`` replaced by the new ones, and a note for
    each old name used."""
    renamed = old_flags(script)
    out: list[str] = []
    notes: list[str] = []
    for token in argv:
        name, sep, value = token.partition("=")
        new = renamed.get(name.replace("_", "-")) if token.startswith("--") else None
        if new is not None:
            notes.append(f"note: {name} is deprecated and goes in the next release; use {new}")
            token = new + sep + value
        out.append(token)
    return out, notes


def given_fields(argv: Sequence[str], args_cls: type) -> set[str]:
    """The fields of ``args_cls`` whose flags appear in ``argv`` (``--no-cbd`` gives ``cbd``).

    Example:
        >>> sorted(given_fields(["--seed", "3", "--no-progress", "x"], RunArgs))
        ['progress', 'seed']
    """
    names = {f.name for f in dataclasses.fields(args_cls)}
    given: set[str] = set()
    for token in argv:
        if not token.startswith("--"):
            continue
        name = token[2:].split("=", 1)[0].replace("-", "_")
        if name not in names and name.startswith("no_"):
            name = name[3:]
        if name in names:
            given.add(name)
    return given


def resumed_args(args: Any, given: set[str], script: str) -> Any:
    """``args`` with every flag not in ``given`` taken from ``--resume``'s checkpoint, so that
    ``--resume RUN_DIR`` alone continues the run with the flags it was started with."""
    manifest = checkpoint.read_manifest(args.resume, script)
    saved = rename_config(dict(manifest.get("config", {})), script)
    values: dict[str, Any] = {}
    for field in dataclasses.fields(args):
        if field.name in given or field.name == "resume" or field.name not in saved:
            continue
        value = saved[field.name]
        values[field.name] = tuple(value) if isinstance(getattr(args, field.name), tuple) else value
    return dataclasses.replace(args, **values)


def one_line(exc: BaseException) -> str:
    """An exception's message on one line, whatever it held."""
    return " ".join(str(exc).split()) or type(exc).__name__


def fail(message: str) -> NoReturn:
    """Bad input: ``error: <message>`` on stderr, exit status 2."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def prepare(args: Any, given: set[str], script: str, validate: Callable[[Any], None]) -> Any:
    """Every check before anything is written (``validate`` runs :func:`check_run_flags` too);
    returns the args the run will use."""
    if args.resume:
        args = resumed_args(args, given, script)
    if args.eval_only and args.load_model:  # the env the model was trained on, unless given
        meta = models.file_meta(args.load_model)
        if "env_id" not in given and isinstance(meta.get("env_id"), str):
            args = dataclasses.replace(args, env_id=meta["env_id"])
        if "env_kwargs" not in given and isinstance(meta.get("env_kwargs"), dict):
            args = dataclasses.replace(args, env_kwargs=json.dumps(meta["env_kwargs"]))
    validate(args)
    if args.resume:
        defaults = checkpoint.config_of(type(args)())
        checkpoint.read_manifest(args.resume, script, checkpoint.config_of(args), defaults)
        if runlog.is_done(args.resume):
            raise ValueError(f"--resume {args.resume!r} has finished (DONE): nothing to resume")
    return args


def run(
    main: Callable[[Any], Any],
    args_cls: type,
    script: str,
    validate: Callable[[Any], None],
    argv: Sequence[str] | None = None,
) -> Any:
    """Parse the flags (``sys.argv`` by default), check them all, then run ``main``.

    Bad input (a ``ValueError`` or ``TypeError`` of the checks, a missing optional package, a
    ``--resume`` checkpoint that is missing, corrupt, of another script or of other flags) is
    one line on stderr and exit status 2, before anything is written. Errors inside ``main``
    are not converted.
    """
    try:
        tyro = importlib.import_module("tyro")
    except ImportError:
        fail(f'{script} needs tyro to read its flags: pip install "cbd-rl[scripts]"')
    argv, notes = rename_deprecated(sys.argv[1:] if argv is None else argv, script)
    for token in argv:
        why = NOT_HERE.get(script, {}).get(token.partition("=")[0].replace("_", "-"))
        if token.startswith("--") and why:
            fail(f"{token.partition('=')[0]} does not apply to {script}: {why}")
    try:
        args = tyro.cli(args_cls, args=argv)
    except BrokenPipeError:  # --help piped into a program that stopped reading (head)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(0)
    try:
        args = prepare(args, given_fields(argv, args_cls), script, validate)
    except (ImportError, gym.error.DependencyNotInstalled) as exc:
        fail(explain_import_error(exc, script))
    except (ValueError, TypeError) as exc:
        fail(one_line(exc))
    for note in notes:
        print(note, file=sys.stderr)
    return main(args)
