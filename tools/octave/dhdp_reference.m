% dhdp_reference.m -- reference numbers for ONE dHDP critic update and ONE
% actor update, computed by the authors' own MATLAB classes (dHDP, CNN, ANN,
% mlp, mlp_forward, mlp_backward of JennieSi-Lab-RLOC/
% Human-robot-collaboration_NeurIPS2022), run unchanged in GNU Octave.
%
% Nothing of the authors' code lives in this repository; point the script at
% your own download of it.
%
% Usage (from the repository root):
%   octave-cli -q tools/octave/dhdp_reference.m AUTHORS_DIR [OUT_JSON]
% or
%   octave-cli -q --eval "authors_dir='AUTHORS_DIR'; out_json='OUT'; run('tools/octave/dhdp_reference.m')"
%
% AUTHORS_DIR is either a flat folder holding dHDP.m (the one from Agent/),
% ANN.m, CNN.m, mlp.m, mlp_forward.m, mlp_backward.m, or a checkout of the
% authors' repository (then Agent/, actor_critic/ and multilayerperceptron/
% are put on the path, Agent/ first, because actor_critic/ holds an older
% dHDP.m with a different constructor).
% OUT_JSON defaults to tests/data/authors_dhdp_updates.json.
%
% See tools/octave/README.md.

1;  % make this a script file so that the helper functions below are local

function s = jnum(x)
  if isnan(x) || isinf(x)
    error('dhdp_reference: non-finite number %g cannot go into JSON', x);
  end
  s = sprintf('%.17g', x);
end

function s = jrow(v)
  v = v(:).';
  parts = arrayfun(@jnum, v, 'UniformOutput', false);
  s = ['[', strjoin(parts, ', '), ']'];
end

function s = jmat(M)
  % row-major nested list: s[i][j] = M(i,j)
  rows = cell(1, size(M, 1));
  for i = 1:size(M, 1)
    rows{i} = jrow(M(i, :));
  end
  s = ['[', strjoin(rows, ', '), ']'];
end

function s = jstr(t)
  t = strrep(t, '\', '\\');
  t = strrep(t, '"', '\"');
  t = strrep(t, sprintf('\r'), '');
  t = strrep(t, sprintf('\n'), '\n');
  t = strrep(t, sprintf('\t'), '\t');
  s = ['"', t, '"'];
end

function q = critic_q(W1, W2, x)
  % the authors' no-bias forward pass, written out: tansig is 2/(1+exp(-v/2))-1
  h = 2 ./ (1 + exp(-0.5 * (x * W1))) - 1;
  q = h * W2;
end

% ---------------------------------------------------------------- arguments
if ~exist('authors_dir', 'var')
  args = argv();
  if numel(args) < 1
    error('usage: octave-cli -q tools/octave/dhdp_reference.m AUTHORS_DIR [OUT_JSON]');
  end
  authors_dir = args{1};
  if numel(args) >= 2
    out_json = args{2};
  end
end
if ~exist('out_json', 'var')
  out_json = fullfile('tests', 'data', 'authors_dhdp_updates.json');
end

if exist(fullfile(authors_dir, 'Agent'), 'dir')
  addpath(fullfile(authors_dir, 'multilayerperceptron'));
  addpath(fullfile(authors_dir, 'actor_critic'));
  addpath(fullfile(authors_dir, 'Agent'));      % added last = searched first
else
  addpath(authors_dir);
end
fprintf('dHDP  : %s\nANN   : %s\nCNN   : %s\nmlp   : %s\nmlp_forward : %s\nmlp_backward: %s\n', ...
        which('dHDP'), which('ANN'), which('CNN'), which('mlp'), ...
        which('mlp_forward'), which('mlp_backward'));
if ~any(strcmp(properties('dHDP'), 'Phase'))
  error('dhdp_reference: the dHDP on the path is not Agent/dHDP.m (no Phase property)');
end

% ---------------------------------------------------------------- the cases
% names, seeds, states and reinforcements.  Weights: uniform in [-1, 1] from
% Octave's legacy generator rand('seed', seed), drawn in the order critic W1
% (7x6), critic W2 (6x1), actor W1 (4x6), actor W2 (6x3), each column-major;
% the critic draws are multiplied by 0.1 as CNN.m does.  The drawn values are
% written to the JSON, which is the reference; nobody needs this generator.
cases = struct( ...
  'name',  {'r_small_critic_runs_100_epochs', 'r_moderate_critic_stops_early', 'r_large_critic_stops_early'}, ...
  'seed',  {101, 202, 303}, ...
  'prev_state', {[0.35, -0.20, 0.10, 0.05], [1.10, -0.45, 0.60, -0.80], [-0.90, 0.75, -0.30, 0.55]}, ...
  'state',      {[0.30, -0.15, 0.12, 0.02], [0.95, -0.30, 0.70, -0.65], [-0.60, 0.40, -0.85, 0.20]}, ...
  'r',          {0.05, 2.0, 30.0});

ver_str = version();
ncase = numel(cases);
case_json = cell(1, ncase);

for k = 1:ncase
  c = cases(k);
  fprintf('\n=== case %d: %s (r = %g) ===\n', k, c.name, c.r);

  % 1. the agent as the authors build it
  agent = dHDP(4, 3, 6, 6, 1, 0);
  assert(agent.gamma == 0.9);
  assert(agent.cnn.nn.bpPara.lr == 0.1 && agent.ann.nn.bpPara.lr == 0.1);
  assert(agent.cnn.nn.bpPara.epoches == 100 && agent.ann.nn.bpPara.epoches == 100);
  assert(agent.cnn.nn.bpPara.target == 0.001 && agent.ann.nn.bpPara.target == 0.01);
  assert(agent.cnn.nn.bias == 0 && agent.ann.nn.bias == 0);
  assert(agent.cnn.nn.momentum == 0 && agent.ann.nn.momentum == 0);

  % 2. overwrite the random initial weights with ours
  rand('seed', c.seed);
  cW1 = 0.1 * (2 * rand(7, 6) - 1);
  cW2 = 0.1 * (2 * rand(6, 1) - 1);
  aW1 = 2 * rand(4, 6) - 1;
  aW2 = 2 * rand(6, 3) - 1;
  agent.cnn.nn.W{1} = cW1;
  agent.cnn.nn.W{2} = cW2;
  agent.ann.nn.W{1} = aW1;
  agent.ann.nn.W{2} = aW2;
  assert(isequal(agent.cnn.nn.W{1}, cW1) && isequal(agent.ann.nn.W{2}, aW2));

  ps = c.prev_state;
  s = c.state;
  r = c.r;

  % 6a. what update() computes before it trains the critic
  prev_action = agent.ann.getAction(ps);
  next_action = agent.ann.getAction(s);
  next_value = agent.cnn.getCost([s, next_action]);
  prev_value = agent.cnn.getCost([ps, prev_action]);
  critic_target = r + agent.gamma * next_value;

  % 4. the published update (status 0)
  msg_pub = evalc('agent_pub = agent.update(ps, s, r, 0);');
  fprintf('%s', msg_pub);
  crit_ep = agent_pub.cnn.nn.bpResult.epoches;
  crit_mse = agent_pub.cnn.nn.bpResult.mse;
  pub_actor_ep = agent_pub.ann.nn.bpResult.epoches;
  pub_actor_mse = agent_pub.ann.nn.bpResult.mse;
  dA1 = max(abs(agent_pub.ann.nn.W{1}(:) - aW1(:)));
  dA2 = max(abs(agent_pub.ann.nn.W{2}(:) - aW2(:)));
  assert(isequal(agent_pub.costhist, prev_value));
  fprintf('critic: %d epochs, mse %.17g (Q(prev) before %.17g, target %.17g)\n', ...
          crit_ep, crit_mse, prev_value, critic_target);
  fprintf('published actor call: %d epochs, mse %.17g, max|dW1| %.3g, max|dW2| %.3g\n', ...
          pub_actor_ep, pub_actor_mse, dA1, dA2);

  % 5. the paper's actor update: target 0, trained critic, original actor
  ann0 = agent.ann;                 % value class: still the original weights
  assert(isequal(ann0.nn.W{1}, aW1) && isequal(ann0.nn.W{2}, aW2));
  msg_act = evalc('[ann2, J2] = ann0.bpUpdateQLearning(agent_pub.cnn, s, 0, [], 0);');
  fprintf('%s', msg_act);
  act_ep = ann2.nn.bpResult.epoches;
  act_mse = ann2.nn.bpResult.mse;
  fprintf('paper actor: %d epochs, mse %.17g, last J %.17g\n', act_ep, act_mse, J2);

  % diagnostics: which input gradient does bp2ann return?
  xa = [s, ann0.getAction(s)];           % the input of the first actor epoch
  [~, g_bp2ann, Jq] = agent_pub.cnn.bp2ann(xa);
  W1 = agent_pub.cnn.nn.W{1};
  W2 = agent_pub.cnn.nn.W{2};
  h = 2 ./ (1 + exp(-0.5 * (xa * W1))) - 1;
  g_no_deriv = Jq * (W2.' * W1.');                         % BV{2}*W{1}'
  g_authors_deriv = Jq * (((1 - h) .* (1 + h) .* W2.') * W1.');  % delta*W{1}'
  g_true = Jq * ((0.25 * (1 - h.^2) .* W2.') * W1.');     % d(0.5 Q^2)/dx
  g_fd = zeros(1, 7);
  eps_fd = 1e-6;
  for i = 1:7
    e = zeros(1, 7); e(i) = eps_fd;
    g_fd(i) = Jq * (critic_q(W1, W2, xa + e) - critic_q(W1, W2, xa - e)) / (2 * eps_fd);
  end
  fprintf('bp2ann action_grad              : %s\n', jrow(g_bp2ann));
  fprintf('  max|. - J*W2''*W1''|  (no tansig derivative) : %.3g\n', max(abs(g_bp2ann - g_no_deriv(5:7))));
  fprintf('  max|. - J*((1-h^2).*W2'')*W1''|              : %.3g\n', max(abs(g_bp2ann - g_authors_deriv(5:7))));
  fprintf('  max|. - true gradient J*dQ/da|              : %.3g (finite difference vs analytic true: %.3g)\n', ...
          max(abs(g_bp2ann - g_true(5:7))), max(abs(g_fd - g_true)));
  % and the weight gradient the critic used in its first epoch (4x the true one?)
  nnc = agent.cnn.nn;
  [nnc, Q0] = mlp_forward(nnc, [ps, prev_action]);
  [nnc, ~] = mlp_backward(nnc, Q0 - critic_target, 0);
  hp = 2 ./ (1 + exp(-0.5 * ([ps, prev_action] * cW1))) - 1;
  gW1_true = (Q0 - critic_target) * [ps, prev_action].' * (0.25 * (1 - hp.^2) .* cW2.');
  fprintf('critic epoch-1 GW{1} / true dE/dW1 : %.17g (max abs diff of 0.25*GW{1} vs true %.3g)\n', ...
          nnc.GW{1}(1,1) / gW1_true(1,1), max(max(abs(0.25 * nnc.GW{1} - gW1_true))));

  % JSON for this case
  msgs = [msg_pub, msg_act];
  case_json{k} = sprintf([ ...
    '{"name": %s, "seed": %d, "prev_state": %s, "state": %s, "reinforcement": %s,\n', ...
    '   "before": {"critic_W1": %s,\n              "critic_W2": %s,\n', ...
    '              "actor_W1": %s,\n              "actor_W2": %s},\n', ...
    '   "prev_action": %s, "next_action": %s, "critic_Q_prev": %s, "critic_Q_next": %s, "critic_target": %s,\n', ...
    '   "after_update": {"critic_W1": %s,\n                    "critic_W2": %s,\n', ...
    '                    "actor_W1": %s,\n                    "actor_W2": %s,\n', ...
    '                    "critic_epochs": %d, "critic_mse": %s, "actor_epochs": %d, "actor_mse": %s,\n', ...
    '                    "actor_max_abs_change": %s},\n', ...
    '   "after_paper_actor": {"actor_W1": %s,\n                         "actor_W2": %s,\n', ...
    '                         "actor_epochs": %d, "actor_mse": %s, "J_last": %s},\n', ...
    '   "bp2ann_action_grad_first_actor_epoch": %s,\n', ...
    '   "octave_messages": %s}'], ...
    jstr(c.name), c.seed, jrow(ps), jrow(s), jnum(r), ...
    jmat(cW1), jmat(cW2), jmat(aW1), jmat(aW2), ...
    jrow(prev_action), jrow(next_action), jnum(prev_value), jnum(next_value), jnum(critic_target), ...
    jmat(agent_pub.cnn.nn.W{1}), jmat(agent_pub.cnn.nn.W{2}), ...
    jmat(agent_pub.ann.nn.W{1}), jmat(agent_pub.ann.nn.W{2}), ...
    crit_ep, jnum(crit_mse), pub_actor_ep, jnum(pub_actor_mse), jnum(max(dA1, dA2)), ...
    jmat(ann2.nn.W{1}), jmat(ann2.nn.W{2}), act_ep, jnum(act_mse), jnum(J2), ...
    jrow(g_bp2ann), jstr(msgs));
end

% ---------------------------------------------------------------- write JSON
source = sprintf([ ...
  'Computed by tools/octave/dhdp_reference.m with the authors'' unchanged files from ', ...
  'github.com/JennieSi-Lab-RLOC/Human-robot-collaboration_NeurIPS2022: Agent/dHDP.m ', ...
  '(last changed in commit a9836f0ace9668b65160b5598ac8ae68c5d8c1a3), actor_critic/ANN.m, ', ...
  'actor_critic/CNN.m, multilayerperceptron/mlp.m, mlp_forward.m, mlp_backward.m ', ...
  '(last changed in commit 17394d456dbe6fc71357442c26d1317897382ee9; repository HEAD ', ...
  '10d809ebc25e7a537bf0fd17a0efeb57eb12def6), run in GNU Octave %s. Per case: ', ...
  'agent = dHDP(4,3,6,6,1,0); cnn.nn.W{1} (7x6), cnn.nn.W{2} (6x1), ann.nn.W{1} (4x6), ', ...
  'ann.nn.W{2} (6x3) overwritten with the ''before'' values; after_update = ', ...
  'agent.update(prev_state, state, r, 0) (published rule; its actor call passes exADP=[] ', ...
  'as the target, so the actor stops at epoch 1 with mse 0 and is unchanged); ', ...
  'after_paper_actor = ann.bpUpdateQLearning(agent_pub.cnn, state, 0, [], 0) with the ', ...
  'original actor and the updated critic. Matrices are MATLAB layouts (W{1}: rows = inputs, ', ...
  'columns = hidden units), nested lists row-major. critic input = [state, action].'], ver_str);

fid = fopen(out_json, 'w');
if fid < 0
  error('dhdp_reference: cannot write %s', out_json);
end
fprintf(fid, '{"source": %s,\n "octave_version": %s,\n "gamma": %s, "lr": %s,\n', ...
        jstr(source), jstr(ver_str), jnum(agent.gamma), jnum(agent.cnn.nn.bpPara.lr));
fprintf(fid, ' "critic_epochs_max": %d, "critic_stop_mse": %s, "actor_epochs_max": %d, "actor_stop_mse": %s,\n', ...
        agent.cnn.nn.bpPara.epoches, jnum(agent.cnn.nn.bpPara.target), ...
        agent.ann.nn.bpPara.epoches, jnum(agent.ann.nn.bpPara.target));
fprintf(fid, ' "cases": [\n  %s\n ]\n}\n', strjoin(case_json, sprintf(',\n  ')));
fclose(fid);
fprintf('\nwrote %s\n', out_json);
clear -all  % (Octave 7 may still print 'ignoring const execution_exception' at exit: harmless)
