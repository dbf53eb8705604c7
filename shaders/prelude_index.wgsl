// Prelude: appended by gpu::shaders to the shaders that name it (see SHADERS there).
//
// Flat invocation index of a 1-D dispatch whose workgroups are split over x and y
// (gpu::groups_2d): gid.x + gid.y * num_workgroups.x * WG. The including shader defines its
// workgroup size as `const WG: u32`.
fn flat(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}
