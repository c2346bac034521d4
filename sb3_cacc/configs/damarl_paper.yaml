# DAMARL with the paper's own hyperparameters (Liu et al., Sec. V: gamma 0.99, actor lr 5e-4, critic
# lr 2.5e-4, 1M steps, Gaussian exploration noise) and its update rule read literally: the critics
# value the proposal (alpha, beta, u_hat), one-step TD targets, unscaled rewards, no anti-saturation
# penalty, no collision cost-to-go. The paper gives no batch size, replay size, warm-up or update
# ratio; these are the values MATD3's defaults had before issue 28 (TD3's 256 and 1M, SB3's 100, one
# gradient step per platoon step). This setting does not learn the task from scratch
# (docs/learner.md, "Learning from scratch"); damarl.yaml is the recipe that does.
# Use: sb3_cacc train --algo damarl --config damarl_paper (merged over damarl.yaml).
algo: damarl
env:
  collision_cost_to_go: false   # a crash ends the episode with its penalty, nothing more
learner:
  learning_rate: 5.0e-4         # actor (paper)
  critic_learning_rate: 2.5e-4  # critics (paper)
  buffer_size: 1000000          # platoon transitions
  learning_starts: 100          # platoon steps
  batch_size: 256
  gradient_steps: -1            # one gradient step per platoon step collected
  critic_action: proposal       # the critics value the policy's (alpha, beta, u_hat)
  n_steps: 1                    # one-step TD
  reward_scale: 1.0
  actor_reg: 0.0
