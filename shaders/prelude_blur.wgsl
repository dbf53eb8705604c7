// The blur taps as pipeline constants BW0..BW24 (taps -BLUR_R..BLUR_R, BLUR_R <= 12; unused 0),
// shared by structural.wgsl's blur_x_const and structural_vec4.wgsl's blur_x4: after the tap
// loops unroll, each weight is a constant instead of a load.
override BW0: f32 = 0.0; override BW1: f32 = 0.0; override BW2: f32 = 0.0; override BW3: f32 = 0.0;
override BW4: f32 = 0.0; override BW5: f32 = 0.0; override BW6: f32 = 0.0; override BW7: f32 = 0.0;
override BW8: f32 = 0.0; override BW9: f32 = 0.0; override BW10: f32 = 0.0; override BW11: f32 = 0.0;
override BW12: f32 = 0.0; override BW13: f32 = 0.0; override BW14: f32 = 0.0; override BW15: f32 = 0.0;
override BW16: f32 = 0.0; override BW17: f32 = 0.0; override BW18: f32 = 0.0; override BW19: f32 = 0.0;
override BW20: f32 = 0.0; override BW21: f32 = 0.0; override BW22: f32 = 0.0; override BW23: f32 = 0.0;
override BW24: f32 = 0.0;

fn blur_weight(i: i32) -> f32 {
    switch (i) {
        case 0: { return BW0; } case 1: { return BW1; } case 2: { return BW2; } case 3: { return BW3; }
        case 4: { return BW4; } case 5: { return BW5; } case 6: { return BW6; } case 7: { return BW7; }
        case 8: { return BW8; } case 9: { return BW9; } case 10: { return BW10; } case 11: { return BW11; }
        case 12: { return BW12; } case 13: { return BW13; } case 14: { return BW14; } case 15: { return BW15; }
        case 16: { return BW16; } case 17: { return BW17; } case 18: { return BW18; } case 19: { return BW19; }
        case 20: { return BW20; } case 21: { return BW21; } case 22: { return BW22; } case 23: { return BW23; }
        default: { return BW24; }
    }
}

