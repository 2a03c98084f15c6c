% SPDX-License-Identifier: Apache-2.0
% Reads the .mat result of `mlid estimate ... --mat result.mat` in Octave (or MATLAB) and
% prints the estimates with their standard deviations, R and the fit of the first output.
%
%   mlid estimate examples/hfb320/estimate.toml --mat hfb320_result.mat
%   octave-cli examples/octave/read_result.m hfb320_result.mat
%
% Expected output: the 11 HFB-320 derivatives (Cmq about -26.94 +- 0.34), the noise
% variances of the seven outputs and the residual rms of V. The variables are listed in
% docs/python.md ("The .mat result").
args = argv();
if isempty(args)
  file = 'hfb320_result.mat';
else
  file = args{1};
end
r = load(file);
n = numel(r.parameter_names);
if numel(r.parameter_values) ~= n || numel(r.parameter_cramer_rao_sigma) ~= n
  error('%s: %d parameter names but %d values', file, n, numel(r.parameter_values));
end
printf('%s: %s, %d iterations\n', file, r.termination, r.iterations);
printf('%-8s %12s %10s %10s %s\n', 'name', 'value', 'CR sigma', 'corrected', 'unit');
for i = 1:numel(r.parameter_names)
  if r.parameter_free(i)
    printf('%-8s %12.5f %10.5f %10.5f %s\n', r.parameter_names{i}, r.parameter_values(i), ...
           r.parameter_cramer_rao_sigma(i), r.parameter_corrected_sigma(i), r.parameter_units{i});
  else
    printf('%-8s %12.5f %10s %10s %s (held)\n', r.parameter_names{i}, r.parameter_values(i), ...
           '-', '-', r.parameter_units{i});
  end
end
printf('R (diagonal):');
printf(' %.4g', diag(r.R));
printf('\n');
% Time histories: column 1 time, then the measured outputs, then the model outputs.
h = r.time_histories_1;
ny = numel(r.output_names);
if columns(h) ~= 1 + 2 * ny || ~all(size(r.R) == [ny ny])
  error('%s: time_histories_1 has %d columns and R is %dx%d for %d outputs', file, ...
        columns(h), rows(r.R), columns(r.R), ny);
end
residual = h(:, 2) - h(:, 2 + ny);
printf('segment %s: %d samples, %s rms residual %.4g %s\n', r.segment_names{1}, rows(h), ...
       r.output_names{1}, sqrt(mean(residual .^ 2)), r.output_units{1});
