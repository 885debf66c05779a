"""`coto render`: one episode of any controller as an animated GIF, to watch instead of read.

  coto render --mode coto --policy results/coto-ppo/policy.pt --deterministic --out runs/render/coto.gif
  coto render --mode to --planner-preset progress --episode 3 --out runs/render/to.gif

Each frame is the environment's own chase camera (``CarFlagRunEnv(render_mode='rgb_array')``, PyBullet's
TinyRenderer: no display needed) beside a top-down map of the episode so far: the path, coloured by who drove
each step in CoTO mode (the TO or the policy), the flags reached and the current one, and a caption with the
step, the return and the controller. The episode is an evaluation episode (``--episode i`` is held-out seed
``1_000_000_000 + i``, the seeds of ``coto evaluate``), with the same controller options as ``coto evaluate``;
rendering does not change the episode (the last line printed, one JSON object, has its return, which equals
``coto evaluate``'s for that seed).
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from coto_bag.command_line import print_json_result

#: Colours of the map: the TO's steps, the policy's, the flags.
TO_COLOUR = (31, 119, 180)
POLICY_COLOUR = (255, 127, 14)
FLAG_COLOUR = (214, 39, 40)
REACHED_COLOUR = (44, 160, 44)
MAP_SIZE_PX = 240
MAP_HALF_WIDTH_M = 6.0          # the goal square is 10 m x 10 m around the start; a margin for overshoots


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from coto_planner.evaluation import add_planner_arguments

    from coto_arbiter.arbitration_config import ArbitrationConfig
    from coto_config.options import add_arguments as add_config_arguments

    from coto_cli.evaluate import MODE_FLAG, add_arbitration_arguments

    add_config_arguments(parser, ArbitrationConfig, MODE_FLAG, required=('mode',))
    parser.add_argument('--policy', type=Path, help='policy or checkpoint file (modes policy and coto)')
    parser.add_argument('--deterministic', action='store_true', help="the Beta distribution's mode, not samples")
    parser.add_argument('--episode', type=int, default=0,
                        help='which evaluation episode of the set (default 0: seed 1_000_000_000 of dev)')
    parser.add_argument('--episode-set', choices=('dev', 'test'), default='dev',
                        help='dev (seeds 1_000_000_000 + EPISODE; default) or test (1_500_000_000 + EPISODE)')
    parser.add_argument('--out', type=Path, required=True, help='the GIF to write')
    parser.add_argument('--every', type=int, default=2,
                        help='keep every EVERY-th control step as a frame (default 2: 10 frames per second of '
                             'the 20 Hz episode, played in real time)')
    parser.add_argument('--scale', type=int, default=2,
                        help='enlarge every frame this many times (default 2: 1120 x 552 pixels)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--env-config', type=Path, help='YAML file overriding CarFlagRunConfig fields')
    add_arbitration_arguments(parser)
    add_planner_arguments(parser)


class MapCanvas:
    """The top-down map: world metres to pixels (x right, y up), drawn with PIL."""

    def __init__(self, size_px: int = MAP_SIZE_PX, half_width_m: float = MAP_HALF_WIDTH_M) -> None:
        self.size_px = size_px
        self.scale = size_px / (2.0 * half_width_m)

    def pixel(self, x: float, y: float) -> tuple[float, float]:
        centre = self.size_px / 2.0
        return centre + x * self.scale, centre - y * self.scale

    def draw(self, path: list[tuple[float, float, bool]], flags_reached: list[tuple[float, float]],
             goal: tuple[float, float], yaw: float):
        from PIL import Image, ImageDraw

        image = Image.new('RGB', (self.size_px, self.size_px), (250, 250, 250))
        draw = ImageDraw.Draw(image)
        # 1 m grid, the 10 m x 10 m goal square darker.
        for metre in range(-6, 7):
            u, _ = self.pixel(metre, 0.0)
            _, v = self.pixel(0.0, metre)
            draw.line([(u, 0), (u, self.size_px)], fill=(212, 212, 212))
            draw.line([(0, v), (self.size_px, v)], fill=(212, 212, 212))
        draw.rectangle([self.pixel(-5.0, 5.0), self.pixel(5.0, -5.0)], outline=(150, 150, 150))
        for (x0, y0, _), (x1, y1, by_policy) in zip(path, path[1:]):
            draw.line([self.pixel(x0, y0), self.pixel(x1, y1)], fill=POLICY_COLOUR if by_policy else TO_COLOUR,
                      width=2)
        for x, y in flags_reached:
            u, v = self.pixel(x, y)
            draw.ellipse([u - 4, v - 4, u + 4, v + 4], outline=REACHED_COLOUR, width=2)
        u, v = self.pixel(*goal)
        draw.ellipse([u - 5, v - 5, u + 5, v + 5], fill=FLAG_COLOUR)
        if path:
            x, y, _ = path[-1]
            u, v = self.pixel(x, y)
            tip = (u + 9 * math.cos(yaw), v - 9 * math.sin(yaw))
            draw.line([(u, v), tip], fill=(0, 0, 0), width=3)
            draw.ellipse([u - 3, v - 3, u + 3, v + 3], fill=(0, 0, 0))
        return image


def _frame(camera: np.ndarray, canvas_image, caption: str, legend: bool):
    from PIL import Image, ImageDraw

    camera_image = Image.fromarray(camera)
    height = max(camera_image.height, canvas_image.height)
    frame = Image.new('RGB', (camera_image.width + canvas_image.width, height + 36), (255, 255, 255))
    frame.paste(camera_image, (0, 0))
    frame.paste(canvas_image, (camera_image.width, 0))
    draw = ImageDraw.Draw(frame)
    draw.text((6, height + 4), caption, fill=(0, 0, 0))
    x = 6
    items = [('TO drives', TO_COLOUR), ('policy drives', POLICY_COLOUR)] if legend else []
    items += [('flag', FLAG_COLOUR), ('flag reached', REACHED_COLOUR)]
    for label, colour in items:
        draw.rectangle([x, height + 22, x + 10, height + 32], fill=colour)
        draw.text((x + 14, height + 21), label, fill=(0, 0, 0))
        x += 20 + 7 * len(label)
    draw.text((camera_image.width + 4, 2), 'top-down, 1 m grid', fill=(90, 90, 90))
    return frame


def render_episode(args: argparse.Namespace) -> dict:
    """Run the episode ``args`` describe and write its GIF; returns a summary (ValueError on bad arguments)."""
    from coto_arbiter.arbitration import Mode
    from coto_arbiter.evaluation import make_controller
    from coto_sim.car_flag_run import CarFlagRunEnv
    from coto_sim.rollout import run_episodes

    from coto_cli.evaluate import config_from_arguments

    if args.episode < 0:
        raise ValueError('--episode must be >= 0')
    if args.every < 1:
        raise ValueError('--every must be >= 1')
    if not 1 <= args.scale <= 8:
        raise ValueError(f'--scale must be 1 to 8, got {args.scale}')
    if args.out.suffix.lower() != '.gif':
        raise ValueError(f'--out {args.out}: the file must end in .gif')
    if args.out.exists() and args.out.is_dir():
        raise ValueError(f'--out {args.out} is a directory, expected a .gif file to write')
    # One episode of coto evaluate's: the same configuration, built once from the flags.
    config = config_from_arguments(argparse.Namespace(**{**vars(args), 'trials': 1, 'first_trial': args.episode}))
    mode, env_config = config.mode, config.env
    controller = make_controller(config)
    seed = config.episodes.seeds()[0]
    env = CarFlagRunEnv(env_config, render_mode='rgb_array')
    canvas = MapCanvas()
    frames = []
    path: list[tuple[float, float, bool]] = []
    flags_reached: list[tuple[float, float]] = []
    totals = {'return': 0.0, 'policy_steps': 0}
    goal_before: dict[str, tuple[float, float]] = {}
    label = {Mode.TO: 'TO alone', Mode.POLICY: 'policy alone', Mode.COTO: 'CoTO-PPO'}[mode] + \
        (' (deterministic)' if args.deterministic and mode is not Mode.TO else '')

    from tqdm import tqdm

    bar = tqdm(total=env_config.episode_steps, unit='step', desc=f'rendering {args.out.name}',
               disable=args.no_progress)

    def on_step(record) -> None:
        bar.update(1)
        car = env.car_state()
        by_policy = bool(record.controller_info.get('policy_share', mode is Mode.POLICY))
        totals['return'] += record.reward
        totals['policy_steps'] += by_policy
        if not path:
            path.append((0.0, 0.0, by_policy))
        if record.env_info.get('goal_reached'):
            flags_reached.append(goal_before['xy'])          # the flag this step reached (it has moved since)
        goal_before['xy'] = tuple(float(g) for g in env.goal)
        path.append((car.x, car.y, by_policy))
        if record.step % args.every and not (record.terminated or record.truncated):
            return
        who = ('policy' if by_policy else 'TO') if mode is Mode.COTO else label
        caption = (f'{label}, episode {args.episode}   t = {(record.step + 1) * env_config.control_dt:4.1f} s   '
                   f'return {totals["return"]:5.2f} m   flags {len(flags_reached)}' +
                   (f'   now: {who}' if mode is Mode.COTO else ''))
        image = canvas.draw(path, flags_reached, tuple(float(g) for g in env.goal), car.yaw)
        frame = _frame(env.render(), image, caption, legend=mode is Mode.COTO)
        if args.scale > 1:
            frame = frame.resize((frame.width * args.scale, frame.height * args.scale), resample=0)  # 0: NEAREST
        frames.append(frame)

    class FirstGoal:
        """Notes the episode's first flag after the reset (the controller's reset comes right after it)."""

        def __init__(self, inner) -> None:
            self.inner = inner

        def reset(self, environment) -> None:
            goal_before['xy'] = tuple(float(g) for g in environment.goal)
            self.inner.reset(environment)

        def act(self, environment, observation):
            return self.inner.act(environment, observation)

        def episode_info(self) -> dict:
            return getattr(self.inner, 'episode_info', dict)()

    try:
        (result,) = run_episodes(env, FirstGoal(controller), [seed], progress=False, on_step=on_step)
    finally:
        env.close()
        bar.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    duration_ms = round(1000.0 * env_config.control_dt * args.every)
    palette = [frame.convert('P', palette=1, colors=128) for frame in frames]   # 1 = Image.ADAPTIVE
    palette[0].save(args.out, save_all=True, append_images=palette[1:], duration=duration_ms, loop=0,
                    optimize=True)
    summary = {'mode': config.arbitration.mode, 'deterministic': config.is_deterministic,
               'episode': args.episode, 'episode_set': config.episodes.episode_set, 'seed': seed, 'episode_return': result.episode_return,
               'goals_reached': result.goals_reached, 'frames': len(frames), 'gif': str(args.out),
               'gif_bytes': args.out.stat().st_size}
    if mode is Mode.COTO:
        summary['policy_share'] = totals['policy_steps'] / max(1, result.steps)
    return summary


def run(args: argparse.Namespace) -> int:
    """Render; print the summary as one JSON object: 0; 2 with one line on stderr for what cannot be used."""
    return print_json_result('coto render', lambda: render_episode(args))
