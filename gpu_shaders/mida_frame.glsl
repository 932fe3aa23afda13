/* Per volume pass uniforms (std140: vec4 and mat4 only), the one source of the block's layout:
 * gpu_shaders.frame_layout reads it, engine/frame.py pack_uniforms packs it by name. A region's
 * <region>_* members are packed by its mode (modes/<mode>.py pack) and its shading
 * capability (modes/shading.py pack). */
struct MidaFrame {
  mat4 ndc_to_world;
  mat4 world_to_index;
  mat4 world_to_camera;   /* scene camera's view-projection, for 2D envelope frame coordinates */
  vec4 view_z_row;        /* view-space z of a world point is dot(view_z_row, vec4(p, 1)) */
  vec4 dims;              /* voxel counts ni, nj, nk; w: maximum number of steps */
  vec4 march;             /* step (world units), opacity exponent, jitter on, frame */
  vec4 sampling;          /* x: the sample index of this pass in an accumulation (the jitter's seed) */
  vec4 pixels;            /* rect offset x, y in the full frame; full width, height */
  vec4 cells;             /* macro-cell counts along i, j, k (volume/macro.py) */
  vec4 cell_edges;        /* macro-cell edge in voxels along i, j, k */
  vec4 visible_lo;        /* index-space box of the cells some style can see (xyz) */
  vec4 visible_hi;
  vec4 bricks;            /* with BRICKS: the bricks' stride in voxels along i, j, k (volume/bricks.py) */
  vec4 brick_counts;      /* bricks along i, j, k; w: all of them */
  vec4 outside_range;     /* the region's style, packed by its mode; MIDA: low, high,
                             1 / (high - low) or 0 when invisible, gamma */
  vec4 outside_color;     /* MIDA: compensated base colour, opacity scale */
  vec4 outside_params;    /* a mode's further numbers (MIDA: 1 with a colour ramp) */
  vec4 outside_lighting;  /* the shading modes' (modes/shading.py pack): 1 when shaded, gradient-opacity
                             weight, 1 for the scene's lights, 0 */
  vec4 outside_shading;   /* and Blinn-Phong's ambient, diffuse, specular, shininess */
  vec4 outside_gains;     /* MIDA: x the MIP colour's gain over the accumulated colour's */
  vec4 outside_illumination;  /* the shading's shadows and occlusion (modes/shading.py pack): shadow strength,
                                 ambient occlusion strength, 0, 0 (zeros where the style reads no illumination) */
  vec4 outside_majorant[MAJORANT_ROWS];  /* the cinematic mode's: extinction bounds over its range's parts */
  vec4 inside_range;
  vec4 inside_color;
  vec4 inside_params;
  vec4 inside_lighting;
  vec4 inside_shading;
  vec4 inside_gains;
  vec4 inside_illumination;
  vec4 inside_majorant[MAJORANT_ROWS];
  vec4 envelope;          /* field texels fi, fj, fk; w: threshold, or 0 without envelope */
  vec4 envelope_color;    /* surface colour, surface opacity */
  vec4 field_march;       /* crossing search step (world units), most search points on a ray */
  vec4 screen;            /* stroke count, threshold, frame aspect (w / h), 1 on the last pass */
  vec4 screen_color;      /* 2D envelope colour, opacity */
  vec4 screen_flags;      /* show edges (1/0) */
  vec4 meshes;            /* transparent layers; 1 when this pass composites the meshes; 1 with a volume;
                             1 when the scene has meshes (the mesh textures are valid) */
  vec4 background;        /* premultiplied world colour, under everything on the last pass (0: film transparent) */
  vec4 world;             /* the World's colour (a uniform environment's radiance), whatever the film; w 1 */
  vec4 lights;            /* x: scene lights in light_* (0: the headlight) */
  vec4 light_pos[MAX_LIGHTS];    /* sun: unit direction towards it, w 0; point, spot: world position, w 1, 2 */
  vec4 light_color[MAX_LIGHTS];  /* colour x energy (sun strength; point, spot power / (4 pi^2)); w: spot cos(half angle) */
  vec4 light_dir[MAX_LIGHTS];    /* spot: unit direction it shines in; w: the blend's width in cos units */
  vec4 light_shape[MAX_LIGHTS];  /* the path tracer's light extents (modes/light_extents.py members): kind
                                    (0 sharp, 1 sun cone, 2 sphere, 3 rectangle, 4 ellipse), cos(half angle),
                                    radius or the area's intensity factor */
  vec4 light_u[MAX_LIGHTS];      /* area: half axes along the light's x and y (world) */
  vec4 light_v[MAX_LIGHTS];
  vec4 strokes[MAX_SCREEN_STROKES];  /* frame u, v, radius (frame heights), signed strength */
  vec4 cutters;                      /* the volume's cutters (cutters.glsl): count; 1 where the outside, the
                                        inside style has a colour ramp (a ramp cap reads it) */
  mat4 cutter_matrix[MAX_CUTTERS];   /* world to the unit shape's space */
  vec4 cutter_params[MAX_CUTTERS];   /* shape, invert, operation (CUT_*), cap (0 none, 1 grey, 2 ramp) */
  vec4 cutter_cap[MAX_CUTTERS];      /* 0, the grey cap's window low, 1 / its width, 1 where its surface's
                                        normal shades the samples next to it (cut_normals.glsl) */
  vec4 cut_normals;                  /* consistent clipping (cut_normals.glsl): the layer's width (world units),
                                        1 where the 3D envelope cuts, 1 where the 2D envelope does, 0 */
  vec4 slices;            /* x: the slice planes drawn (WITH_SLICES, slices.glsl; engine/frame.py slice_members) */
  vec4 slice_x[MAX_SLICES];      /* world -> a slice's rectangle coordinates (x, y in [-1, 1] on it) */
  vec4 slice_y[MAX_SLICES];
  vec4 slice_z[MAX_SLICES];      /* and the signed world distance from its plane */
  vec4 slice_style[MAX_SLICES];  /* window low, 1 / width; opacity; source: 0 grey, 1 outside ramp, 2 inside ramp */
  vec4 slice_flags[MAX_SLICES];  /* nearest voxel (1/0), cut (1/0), the camera's side of the plane (+1, -1, 0 on it) */
  vec4 label_shown[LABEL_SHOWN_ROWS];    /* the Label Colours mode: 1 where label number 4 row + column is
                                            drawn (its opacity above 0), 0 for none and the hidden ones */
};
