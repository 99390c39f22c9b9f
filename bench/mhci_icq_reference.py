"""MHCI + ICQ in PyTorch from Python: the reference the Rust learner is measured against.

The same networks, losses and optimisers as `learner/` (see `learner/src/trainer.rs` for the
algorithm and `shared/design/algorithms.md` for where it comes from), written the way the public
ICQ code (PyMARL style) writes them:

- batch-major tensors (B, T + 1, ...), the agent run step by step over t like PyMARL's
  `mac.forward(batch, t)`;
- the critic on the concatenated input `[s, o_i, e_i]` over every row of the batch, padded or
  not, the state repeated for each agent (`_build_critic_inputs`);
- the target critic over all T + 1 rows, the actor's Q values from their own critic forward
  (taken, as in the Rust learner, before this batch's critic update), the mixer's weights for the
  actor from a second mixer forward;
- one critic step per batch (like the Rust learner; the public code steps once per time step).

The communication module runs once over the whole batch (its messages do not depend on the
recurrence). Modes:

    PYTHONPATH=~/.cache/offcomm/torch-2.13.0 python3 bench/mhci_icq_reference.py [--seconds 10]
        training steps per second at batch 16 and 32, one thread (Room shape: n 8, T 20,
        obs 21, state 32, 5 actions, comm_dim 3)
    ... mhci_icq_reference.py --check FILE.safetensors
        loads weights, two batches and the Rust learner's losses (written by the learner's test
        `the_python_reference_computes_the_same_losses` when OFFCOMM_REFERENCE_OUT is set),
        recomputes the losses of batch 1, takes one step, recomputes those of batch 2, and
        compares.
"""

import argparse
import copy
import json
import struct
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

N, OBS, STATE, ACTIONS, COMM, T = 8, 21, 32, 5, 3, 20
HEADS, COMM_HIDDEN, KEY_DIM, RNN_HIDDEN, CRITIC_HIDDEN, EMBED = 3, 64, 16, 64, 256, 32
ACTOR_LR, COMM_LR, CRITIC_LR, ALPHA, EPS, CLIP = 5e-4, 5e-4, 1e-4, 0.99, 1e-5, 20.0
BETA, BETA_Q, GAMMA, LAMBDA, TARGET_INTERVAL, EPSILON = 0.1, 1000.0, 0.99, 0.75, 600, 0.01


def two_layer(i, h, o):
    return nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, o))


class Agent(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(OBS + ACTIONS + N + N * COMM, RNN_HIDDEN)
        self.rnn = nn.GRUCell(RNN_HIDDEN, RNN_HIDDEN)
        self.fc2 = nn.Linear(RNN_HIDDEN, ACTIONS)

    def forward(self, inputs, h):
        h = self.rnn(F.relu(self.fc1(inputs)), h)
        return self.fc2(h), h


class Comm(nn.Module):
    def __init__(self):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(OBS + N, COMM_HIDDEN), nn.ReLU(), nn.Linear(COMM_HIDDEN, COMM_HIDDEN), nn.ReLU())
        self.heads = nn.ModuleList([two_layer(COMM_HIDDEN, COMM_HIDDEN, N * COMM) for _ in range(HEADS)])
        self.extra = two_layer(COMM_HIDDEN, COMM_HIDDEN, N * COMM)
        self.query = two_layer(OBS + N, COMM_HIDDEN, HEADS * KEY_DIM)
        self.key = two_layer(COMM, COMM_HIDDEN, KEY_DIM)
        bound = 1.0 / ((HEADS + 1) * COMM) ** 0.5
        self.fusion = nn.Parameter(torch.empty(COMM, (HEADS + 1) * COMM).uniform_(-bound, bound))

    def forward(self, x):
        lead = x.shape[:-1]
        hidden = self.trunk(x)
        heads = torch.stack([h(hidden).view(*lead, N, COMM) for h in self.heads], -2)  # (.., n, k, p)
        extra = self.extra(hidden.detach()).view(*lead, N, COMM)
        sent = torch.cat([heads.detach().flatten(-2), extra], -1) @ self.fusion.t()  # (.., n, p)
        return heads, sent

    def probs(self, x, messages):
        q = self.query(x).view(*x.shape[:-1], HEADS, KEY_DIM)
        # Each receiver's p-vector alike, by direction, averaged (as learner/src/comm.rs).
        norm = messages.square().sum(-1, keepdim=True).sqrt()
        k = self.key[2](F.relu(self.key[0](messages / norm.clamp_min(1e-30))).mean(-2))
        return torch.softmax((q * k.unsqueeze(-2)).sum(-1), -1)


class ICQCritic(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(STATE + OBS + N, CRITIC_HIDDEN)
        self.fc2 = nn.Linear(CRITIC_HIDDEN, CRITIC_HIDDEN)
        self.fc_v = nn.Linear(CRITIC_HIDDEN, 1)
        self.fc3 = nn.Linear(CRITIC_HIDDEN, ACTIONS)

    def forward(self, inputs):
        x = F.relu(self.fc1(inputs))
        x = F.relu(self.fc2(x))
        return self.fc3(x) + self.fc_v(x)


class Mixer(nn.Module):
    def __init__(self):
        super().__init__()
        self.hyper_w1 = nn.Linear(STATE, EMBED * N)
        self.hyper_wf = nn.Linear(STATE, EMBED)

    def k(self, states):
        lead = states.shape[:-1]
        w1 = torch.abs(self.hyper_w1(states)).view(-1, N, EMBED)
        wf = torch.abs(self.hyper_wf(states)).view(-1, EMBED, 1)
        k = torch.bmm(w1, wf).view(-1, N)
        k = k / k.sum(-1, keepdim=True).clamp_min(1e-12)
        return k.view(*lead, N)


def masked_softmax_over_batch(x, mask):
    held = mask > 0.5
    w = torch.softmax(x.masked_fill(~held, float("-inf")), 0).masked_fill(~held, 0.0)
    return w * mask.sum(0, keepdim=True)


def build_td_lambda_targets(rewards, terminated, mask, target_qs, gamma, td_lambda):
    # PyMARL's: target_qs (B, T + 1), the others (B, T).
    ret = target_qs.new_zeros(*target_qs.shape)
    ret[:, -1] = target_qs[:, -1] * (1 - torch.sum(terminated, dim=1))
    for t in range(ret.shape[1] - 2, -1, -1):
        ret[:, t] = td_lambda * gamma * ret[:, t + 1] + mask[:, t] * (
            rewards[:, t] + (1 - td_lambda) * gamma * target_qs[:, t + 1] * (1 - terminated[:, t])
        )
    return ret[:, :-1]


class Learner:
    def __init__(self):
        self.agent, self.comm, self.critic, self.mixer = Agent(), Comm(), ICQCritic(), Mixer()
        self.target_critic, self.target_mixer = copy.deepcopy(self.critic), copy.deepcopy(self.mixer)
        comm_rl = list(self.comm.extra.parameters()) + [self.comm.fusion]
        comm_im = [p for n, p in self.comm.named_parameters() if not (n.startswith("extra") or n == "fusion")]
        self.actor_params = list(self.agent.parameters()) + comm_rl
        self.comm_params = comm_im
        self.c_params = list(self.critic.parameters()) + list(self.mixer.parameters())
        opt = lambda ps, lr: torch.optim.RMSprop(ps, lr=lr, alpha=ALPHA, eps=EPS)
        self.agent_optimiser = opt(self.actor_params, ACTOR_LR)
        self.comm_optimiser = opt(self.comm_params, COMM_LR)
        self.critic_optimiser = opt(list(self.critic.parameters()), CRITIC_LR)
        self.mixer_optimiser = opt(list(self.mixer.parameters()), CRITIC_LR)
        self.critic_steps = 0

    def _build_critic_inputs(self, batch):
        bs, max_t = batch["state"].shape[:2]
        return torch.cat(
            [
                batch["state"].unsqueeze(2).repeat(1, 1, N, 1),
                batch["obs"],
                torch.eye(N).unsqueeze(0).unsqueeze(0).expand(bs, max_t, -1, -1),
            ],
            dim=-1,
        )

    def losses(self, batch):
        obs, state, actions = batch["obs"], batch["state"], batch["actions"]
        bs, t_max = actions.shape[:2]
        avail = batch["avail"][:, :-1]
        terminated, rewards = batch["terminated"], batch["reward"]
        mask = batch["filled"].clone()
        mask[:, 1:] = mask[:, 1:] * (1 - terminated[:, :-1])
        agent_mask = mask.unsqueeze(-1).expand(bs, t_max, N)
        eye = torch.eye(N).expand(bs, t_max, N, N)

        # Communication over the whole batch, and its imitation loss (Eq. 11).
        x = torch.cat([obs[:, :-1], eye], -1)
        heads, sent = self.comm(x)
        messages = batch["messages"]
        errors = ((heads - messages.unsqueeze(-2)) ** 2).mean((-3, -1))
        prob = self.comm.probs(x, messages)
        held = agent_mask
        imitation = ((prob * errors).sum(-1) * held).sum() / held.sum().clamp_min(1.0)

        # The agents, step by step.
        h = torch.zeros(bs * N, RNN_HIDDEN)
        onehot = F.one_hot(actions, ACTIONS).float()
        outs = []
        for t in range(t_max):
            last = onehot[:, t - 1] if t > 0 else torch.zeros_like(onehot[:, 0])
            received = sent[:, t].transpose(1, 2).reshape(bs, N, N * COMM)
            inputs = torch.cat([obs[:, t], last, eye[:, t], received], -1).reshape(bs * N, -1)
            logits, h = self.agent(inputs, h)
            outs.append(logits.view(bs, N, ACTIONS))
        logits = torch.stack(outs, 1)
        pi = torch.softmax(logits.masked_fill(avail < 0.5, -1e10), -1)
        count = avail.sum(-1, keepdim=True).clamp_min(1.0)
        pi = ((1 - EPSILON) * pi + EPSILON / count).masked_fill(avail < 0.5, 0.0)
        pi_taken = torch.gather(pi, 3, actions.unsqueeze(-1)).squeeze(3)
        pi_taken = torch.where(agent_mask > 0.5, pi_taken, torch.ones_like(pi_taken))
        log_pi_taken = torch.log(pi_taken) * agent_mask

        critic_inputs = self._build_critic_inputs(batch)
        # The actor's Q values: the critic before this batch's update.
        with torch.no_grad():
            q_vals = self.critic(critic_inputs)[:, :-1]

        # Critic target: B * softmax_batch(Qtot / beta_q) * Qtot, then TD(lambda). The state
        # after the data has value 0 (no dataset action to evaluate there).
        with torch.no_grad():
            target_q_vals = self.target_critic(critic_inputs)[:, :-1]
            target_taken = torch.gather(target_q_vals, 3, actions.unsqueeze(-1)).squeeze(-1)
            target_tot = (self.target_mixer.k(state[:, :-1]) * target_taken).sum(-1)  # (B, T)
            zero = torch.zeros(bs, 1)
            grid_mask = torch.cat([zero, mask[:, 1:], zero], 1)
            grid = torch.cat([target_tot, zero], 1) * grid_mask
            w = masked_softmax_over_batch(grid / BETA_Q, grid_mask)
            target_q = build_td_lambda_targets(rewards, terminated, mask, w * grid, GAMMA, LAMBDA)

        q = self.critic(critic_inputs[:, :-1])
        q_taken = torch.gather(q, 3, actions.unsqueeze(-1)).squeeze(3)
        q_tot = (self.mixer.k(state[:, :-1]) * q_taken).sum(-1)
        critic_loss = (((q_tot - target_q) * mask) ** 2).sum() / mask.sum()

        q_vals_taken = torch.gather(q_vals, 3, actions.unsqueeze(-1)).squeeze(3)
        baseline = (pi * q_vals).sum(-1).detach()
        advantages = masked_softmax_over_batch((q_vals_taken - baseline) / BETA, agent_mask)
        coe = self.mixer.k(state[:, :-1]).detach()
        actor_loss = -(coe * advantages.detach() * log_pi_taken * agent_mask).sum() / agent_mask.sum()
        return critic_loss, actor_loss, imitation

    def train(self, batch):
        critic_loss, actor_loss, imitation = self.losses(batch)
        self.critic_optimiser.zero_grad()
        self.mixer_optimiser.zero_grad()
        critic_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.c_params, CLIP)
        self.critic_optimiser.step()
        self.mixer_optimiser.step()

        self.agent_optimiser.zero_grad()
        self.comm_optimiser.zero_grad()
        (actor_loss + imitation).backward()
        torch.nn.utils.clip_grad_norm_(self.actor_params, CLIP)
        torch.nn.utils.clip_grad_norm_(self.comm_params, CLIP)
        self.agent_optimiser.step()
        self.comm_optimiser.step()

        self.critic_steps += 1
        if self.critic_steps % TARGET_INTERVAL == 0:
            self.target_critic.load_state_dict(self.critic.state_dict())
            self.target_mixer.load_state_dict(self.mixer.state_dict())
        return critic_loss.item(), actor_loss.item(), imitation.item()


def random_batch(bs, gen):
    obs = (torch.rand(bs, T + 1, N, OBS, generator=gen) < 0.1).float()
    messages = torch.zeros(bs, T, N, N, COMM)
    messages[..., 0] = (torch.rand(bs, T, N, N, generator=gen) < 0.06).float() * 30.0
    return {
        "obs": obs,
        "state": torch.rand(bs, T + 1, STATE, generator=gen),
        "avail": torch.ones(bs, T + 1, N, ACTIONS),
        "actions": torch.randint(0, ACTIONS, (bs, T, N), generator=gen),
        "messages": messages,
        "reward": (torch.rand(bs, T, generator=gen) < 0.2).float(),
        "terminated": torch.zeros(bs, T),
        "filled": torch.ones(bs, T),
    }


def bench(seconds):
    torch.set_num_threads(1)
    print(f"PyTorch {torch.__version__} from Python, {torch.get_num_threads()} thread")
    for bs in (16, 32):
        torch.manual_seed(0)
        learner = Learner()
        gen = torch.Generator().manual_seed(bs)
        batches = [random_batch(bs, gen) for _ in range(4)]
        for b in batches[:3]:
            learner.train(b)
        times, start = [], time.perf_counter()
        while time.perf_counter() - start < seconds:
            t0 = time.perf_counter()
            learner.train(batches[len(times) % len(batches)])
            times.append(time.perf_counter() - t0)
        times.sort()
        mean, median, best = sum(times) / len(times), times[len(times) // 2], times[0]
        print(
            f"batch {bs:>2}: {1 / mean:.1f} steps/s mean, {1 / median:.1f} median, {1 / best:.1f} best "
            f"({1e3 * median:.2f} ms/step median, {len(times)} steps)"
        )


def read_safetensors(path):
    raw = open(path, "rb").read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    data = raw[8 + n :]
    kinds = {"F32": torch.float32, "I64": torch.int64, "F64": torch.float64, "U8": torch.uint8}
    out = {}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        start, end = meta["data_offsets"]
        t = torch.frombuffer(bytearray(data[start:end]), dtype=kinds[meta["dtype"]]) if end > start else torch.empty(0)
        out[name] = t.reshape(meta["shape"]).clone()
    return out


def check(path):
    torch.set_num_threads(1)
    saved = read_safetensors(path)
    learner = Learner()
    # The Rust learner's parameter names -> this module tree.
    names = {
        "agent.fc1": "agent.fc1", "agent.fc2": "agent.fc2", "comm.extra.fc1": "comm.extra.0",
        "comm.extra.fc2": "comm.extra.2", "comm.query.fc1": "comm.query.0", "comm.query.fc2": "comm.query.2",
        "comm.key.fc1": "comm.key.0", "comm.key.fc2": "comm.key.2", "comm.trunk.fc1": "comm.trunk.0",
        "comm.trunk.fc2": "comm.trunk.2", "mixer.hyper_w1": "mixer.hyper_w1", "mixer.hyper_wf": "mixer.hyper_wf",
    }
    for h in range(HEADS):
        names[f"comm.head{h}.fc1"] = f"comm.heads.{h}.0"
        names[f"comm.head{h}.fc2"] = f"comm.heads.{h}.2"
    for layer in ("fc1", "fc2", "fc3", "fc_v"):
        names[f"critic.{layer}"] = f"critic.{layer}"
    modules = {"agent": learner.agent, "comm": learner.comm, "critic": learner.critic, "mixer": learner.mixer}
    own = {f"{m}.{k}": v for m, mod in modules.items() for k, v in mod.state_dict().items()}
    loaded = 0
    with torch.no_grad():
        for key, value in saved.items():
            if not key.startswith("w."):
                continue
            rust = key[2:]
            if rust == "comm.fusion.weight":
                target = "comm.fusion"
            elif rust.startswith("agent.rnn."):
                target = "agent.rnn." + rust.split(".")[-1]
            else:
                prefix, leaf = rust.rsplit(".", 1)
                target = f"{names[prefix]}.{leaf}"
            own[target].copy_(value)
            loaded += 1
    assert loaded == len(own), f"loaded {loaded} of {len(own)} parameters"
    learner.target_critic.load_state_dict(learner.critic.state_dict())
    learner.target_mixer.load_state_dict(learner.mixer.state_dict())

    def batch(i):
        b = {k[len(f"b{i}.") :]: v for k, v in saved.items() if k.startswith(f"b{i}.")}
        b["actions"] = b["actions"].long()
        return b

    expected = saved["expected"].tolist()  # step 1 losses (critic, actor, imitation), then batch 2's
    got = list(learner.train(batch(1)))
    with torch.no_grad():
        got += [x.item() for x in learner.losses(batch(2))]
    worst = 0.0
    for name, e, g in zip(["critic", "actor", "imitation"] * 2, expected, got):
        rel = abs(e - g) / max(abs(e), 1e-6)
        worst = max(worst, rel)
        print(f"{name:>9}: rust {e:.7g}  python {g:.7g}  relative difference {rel:.1e}")
    ok = worst < 1e-4
    print("the same losses" if ok else "DIFFERENT losses")
    return 0 if ok else 1


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--check", metavar="FILE")
    args = parser.parse_args()
    sys.exit(check(args.check) if args.check else bench(args.seconds))
