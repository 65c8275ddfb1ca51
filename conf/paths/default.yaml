# root_dir is where you launch from; data and logs live below it unless you point them elsewhere.
root_dir: ${hydra:runtime.cwd}
data_dir: ${paths.root_dir}/data
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
