//! The wgpu side: adapter and device, the one pipeline, the atlas, readback and unpacking.

use crate::appearance::{Appearance, MaterialGpu, material_bank};
use crate::geometry::{BoxKind, marker_side, scene_boxes};
use crate::{EnvView, Fidelity, ImageBatch, RenderError, RendererConfig};
use envsim::camera::CameraRig;
use envsim::math::{Vec3, rotate_z};
use rayon::prelude::*;
use std::time::Instant;

/// Atlas texels: R = bits of the f32 planar depth, G = grey (bits 0-7), object id (8-14) and
/// safe-to-land bit (15).
const ATLAS_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rg32Uint;
const TEXEL_BYTES: u32 = 8;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GlobalsGpu {
    atlas: [f32; 2],
    near: f32,
    far: f32,
    pad0: u32,
    marker_cells: u32,
    pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ViewGpu {
    origin: [f32; 4],
    intr: [f32; 4],
    tile: [f32; 4],
    sun_dir: [f32; 4],
    sun: [f32; 4],
    ambient: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct BoxGpu {
    center: [f32; 4],
    half: [f32; 4],
    info: [u32; 4],
}

/// Which adapter the renderer runs on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterSummary {
    /// Adapter name, e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`.
    pub name: String,
    /// Backend, e.g. `Vulkan` or `Gl`.
    pub backend: String,
    /// Device type, e.g. `Cpu` (software rasteriser) or `DiscreteGpu`.
    pub device_type: String,
    /// Driver name and version.
    pub driver: String,
    /// Largest texture side; the atlas stacks views in columns at most this tall.
    pub max_texture_dimension: u32,
}

/// Where the time of the last batch went, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RenderStats {
    /// Building and uploading views, boxes and instances.
    pub upload_ms: f64,
    /// Submitting the draw and the copy, until the readback buffer is mapped.
    pub gpu_ms: f64,
    /// Unpacking the atlas into the `[image, channel, h, w]` output.
    pub unpack_ms: f64,
    /// Views (tiles of one camera pose) drawn in the batch.
    pub views: usize,
    /// Box instances drawn in the batch.
    pub instances: usize,
}

/// One camera view: a pose of a pinhole camera and the tile it fills.
struct ViewSpec {
    env: usize,
    origin_body: Vec3,
    /// Rows of the view and the principal point's row within them.
    height: u32,
    cy: f32,
}

/// A view's frustum, for culling boxes on the CPU before they become instances.
struct Frustum {
    origin: Vec3,
    yaw: f32,
    /// fx, fy, cx, cy.
    intr: [f32; 4],
    /// Width and height in pixels.
    size: [f32; 2],
    near: f32,
    far: f32,
}

impl Frustum {
    /// Conservative: false only when all eight corners of the box lie outside one plane of the
    /// frustum (the four image borders, near and far), so a visible box is never culled.
    fn may_see(&self, b: &BoxGpu) -> bool {
        let [fx, fy, cx, cy] = self.intr;
        let [w, h] = self.size;
        let mut outside = [true; 6];
        for corner in 0..8 {
            let sx = if corner & 1 == 0 { -1.0 } else { 1.0 };
            let sy = if corner & 2 == 0 { -1.0 } else { 1.0 };
            let sz = if corner & 4 == 0 { -1.0 } else { 1.0 };
            let local = Vec3::new(sx * b.half[0], sy * b.half[1], sz * b.half[2]);
            let world =
                Vec3::new(b.center[0], b.center[1], b.center[2]) + rotate_z(local, b.center[3]);
            let body = rotate_z(world - self.origin, -self.yaw);
            let (x, y, z) = (body.x, -body.y, -body.z);
            let (uz, vz) = (cx * z + fx * x, cy * z + fy * y);
            let planes = [uz, w * z - uz, vz, h * z - vz, z - self.near, self.far - z];
            for (o, d) in outside.iter_mut().zip(planes) {
                *o &= d < 0.0;
            }
        }
        !outside.iter().any(|&o| o)
    }
}

/// A growable storage buffer.
struct GrowBuffer {
    buffer: wgpu::Buffer,
    capacity: u64,
    usage: wgpu::BufferUsages,
    label: &'static str,
}

impl GrowBuffer {
    fn new(
        device: &wgpu::Device,
        label: &'static str,
        usage: wgpu::BufferUsages,
        capacity: u64,
    ) -> Self {
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: capacity,
            usage: usage | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self {
            buffer,
            capacity,
            usage,
            label,
        }
    }

    /// Writes `data`, reallocating (and returning true) when it does not fit.
    fn write(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, data: &[u8]) -> bool {
        let needed = (data.len() as u64).max(16);
        let grown = needed > self.capacity;
        if grown {
            *self = Self::new(device, self.label, self.usage, needed.next_power_of_two());
        }
        queue.write_buffer(&self.buffer, 0, data);
        grown
    }
}

/// The atlas render targets and the readback buffer for one atlas size.
struct Atlas {
    width: u32,
    height: u32,
    bytes_per_row: u32,
    color: wgpu::Texture,
    color_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    readback: wgpu::Buffer,
}

impl Atlas {
    fn new(device: &wgpu::Device, width: u32, height: u32) -> Self {
        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let color = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("atlas"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: ATLAS_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let depth = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("atlas depth"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: DEPTH_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let bytes_per_row = width * TEXEL_BYTES;
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("atlas readback"),
            size: bytes_per_row as u64 * height as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        Self {
            width,
            height,
            bytes_per_row,
            color_view: color.create_view(&Default::default()),
            depth_view: depth.create_view(&Default::default()),
            color,
            readback,
        }
    }
}

/// The batched camera renderer. Create it once (it owns the GPU device) and call
/// [`render_cameras`](Self::render_cameras) / [`render_combined`](Self::render_combined) per
/// vector step; buffers and the atlas are reused across calls of the same size.
pub struct Renderer {
    cfg: RendererConfig,
    rig: CameraRig,
    summary: AdapterSummary,
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline_low: wgpu::RenderPipeline,
    pipeline_high: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    globals: wgpu::Buffer,
    materials: wgpu::Buffer,
    views: GrowBuffer,
    boxes: GrowBuffer,
    instances: GrowBuffer,
    bind_group: Option<wgpu::BindGroup>,
    atlas: Option<Atlas>,
    max_dim: u32,
    stats: RenderStats,
}

impl Renderer {
    /// Opens a headless adapter (a GPU if there is one, else lavapipe, else llvmpipe GL; the
    /// first that supports clip distances; `WGPU_BACKEND=vulkan|gl` restricts the choice) and
    /// builds the pipeline for `rig`.
    pub fn new(cfg: &RendererConfig, rig: &CameraRig) -> Result<Self, RenderError> {
        cfg.validate().map_err(|(field, why)| {
            RenderError::InvalidBatch(format!("renderer.{field}: {why}"))
        })?;
        let backends =
            wgpu::Backends::from_env().unwrap_or(wgpu::Backends::VULKAN | wgpu::Backends::GL);
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        // Every adapter of the enabled backends, best first: real GPUs before software ones,
        // Vulkan before GL; the first with clip distances wins.
        let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
        if adapters.is_empty() {
            return Err(RenderError::NoAdapter {
                backends: format!("{backends:?}"),
            });
        }
        adapters.sort_by_key(|a| {
            let info = a.get_info();
            let device = match info.device_type {
                wgpu::DeviceType::DiscreteGpu => 0,
                wgpu::DeviceType::IntegratedGpu => 1,
                wgpu::DeviceType::VirtualGpu => 2,
                wgpu::DeviceType::Other => 3,
                wgpu::DeviceType::Cpu => 4,
            };
            (device, info.backend != wgpu::Backend::Vulkan)
        });
        let Some(adapter) = adapters
            .iter()
            .find(|a| a.features().contains(wgpu::Features::CLIP_DISTANCES))
        else {
            let names: Vec<String> = adapters
                .iter()
                .map(|a| format!("{} ({:?})", a.get_info().name, a.get_info().backend))
                .collect();
            return Err(RenderError::Unsuitable {
                adapter: names.join(", "),
                reason: "no clip-distance support (wgpu feature CLIP_DISTANCES)".into(),
            });
        };
        let info = adapter.get_info();
        let summary = AdapterSummary {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: format!("{} {}", info.driver, info.driver_info)
                .trim()
                .to_string(),
            max_texture_dimension: adapter.limits().max_texture_dimension_2d,
        };
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("renderer"),
            required_features: wgpu::Features::CLIP_DISTANCES,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| RenderError::Device(e.to_string()))?;

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("renderer shader"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shader.wgsl").into()),
        });
        let storage = |binding| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: true },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("renderer bindings"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                storage(1),
                storage(2),
                storage(3),
                storage(4),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("renderer layout"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let make_pipeline = |fs: &str| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("boxes"),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    strip_index_format: None,
                    front_face: wgpu::FrontFace::Ccw,
                    // Cameras are always outside every box, so back faces are never visible.
                    cull_mode: Some(wgpu::Face::Back),
                    unclipped_depth: false,
                    polygon_mode: wgpu::PolygonMode::Fill,
                    conservative: false,
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(fs),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: ATLAS_FORMAT,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let pipeline_low = make_pipeline("fs_low");
        let pipeline_high = make_pipeline("fs_high");
        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("globals"),
            size: std::mem::size_of::<GlobalsGpu>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bank: Vec<MaterialGpu> = material_bank(cfg.materials);
        let materials = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("materials"),
            size: std::mem::size_of_val(bank.as_slice()) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        queue.write_buffer(&materials, 0, bytemuck::cast_slice(&bank));
        let storage_usage = wgpu::BufferUsages::STORAGE;
        Ok(Self {
            cfg: cfg.clone(),
            rig: *rig,
            summary,
            views: GrowBuffer::new(&device, "views", storage_usage, 1 << 14),
            boxes: GrowBuffer::new(&device, "boxes", storage_usage, 1 << 14),
            instances: GrowBuffer::new(&device, "instances", storage_usage, 1 << 14),
            device,
            queue,
            pipeline_low,
            pipeline_high,
            layout,
            globals,
            materials,
            bind_group: None,
            atlas: None,
            max_dim: limits.max_texture_dimension_2d,
            stats: RenderStats::default(),
        })
    }

    /// The adapter in use.
    pub fn adapter(&self) -> &AdapterSummary {
        &self.summary
    }

    /// The camera rig images are rendered for.
    pub fn rig(&self) -> &CameraRig {
        &self.rig
    }

    /// The renderer settings.
    pub fn config(&self) -> &RendererConfig {
        &self.cfg
    }

    /// Timing breakdown of the last batch.
    pub fn last_stats(&self) -> RenderStats {
        self.stats
    }

    /// Renders the left and right cameras of every env: `2 * envs.len()` images of the rig's
    /// `height x width`, image `2 * env + side` (side 0 left, 1 right).
    pub fn render_cameras(
        &mut self,
        envs: &[EnvView<'_>],
        fidelity: Fidelity,
    ) -> Result<ImageBatch, RenderError> {
        let mut out = ImageBatch::zeros(0, 0, 0);
        self.render_cameras_into(envs, fidelity, &mut out)?;
        Ok(out)
    }

    /// [`render_cameras`](Self::render_cameras) into an existing batch, reusing its memory
    /// (what a training loop should call every step: no allocation, no page faults).
    pub fn render_cameras_into(
        &mut self,
        envs: &[EnvView<'_>],
        fidelity: Fidelity,
        out: &mut ImageBatch,
    ) -> Result<(), RenderError> {
        let k = self.rig.intrinsics;
        let views: Vec<ViewSpec> = (0..envs.len())
            .flat_map(|env| {
                [self.rig.left, self.rig.right].map(|origin_body| ViewSpec {
                    env,
                    origin_body,
                    height: k.height,
                    cy: k.cy,
                })
            })
            .collect();
        self.render_blocks(envs, &views, 1, fidelity, out)
    }

    /// Renders the combined view of every env: `envs.len()` images of `(H + N_c) x W` (140 x
    /// 210 by default), built as envsim's `CameraRig::combined_ray` defines it: rows `0..H/2`
    /// from the left camera, then one row through the optical centre of each intermediate
    /// camera `k` at `t = (k + 0.5) / N_c` on the baseline, then the right camera's rows
    /// `H/2..H`.
    pub fn render_combined(
        &mut self,
        envs: &[EnvView<'_>],
        fidelity: Fidelity,
    ) -> Result<ImageBatch, RenderError> {
        let mut out = ImageBatch::zeros(0, 0, 0);
        self.render_combined_into(envs, fidelity, &mut out)?;
        Ok(out)
    }

    /// [`render_combined`](Self::render_combined) into an existing batch, reusing its memory.
    pub fn render_combined_into(
        &mut self,
        envs: &[EnvView<'_>],
        fidelity: Fidelity,
        out: &mut ImageBatch,
    ) -> Result<(), RenderError> {
        let k = self.rig.intrinsics;
        let half = k.height / 2;
        let n = self.rig.intermediate;
        let mut views = Vec::with_capacity(envs.len() * (n as usize + 2));
        for env in 0..envs.len() {
            views.push(ViewSpec {
                env,
                origin_body: self.rig.left,
                height: half,
                cy: k.cy,
            });
            for j in 0..n {
                views.push(ViewSpec {
                    env,
                    origin_body: self.rig.intermediate_origin(j),
                    height: 1,
                    cy: 0.5,
                });
            }
            views.push(ViewSpec {
                env,
                origin_body: self.rig.right,
                height: k.height - half,
                cy: k.cy - half as f32,
            });
        }
        self.render_blocks(envs, &views, n as usize + 2, fidelity, out)
    }

    /// Renders `views`, whose consecutive groups of `per_block` views stack into one output
    /// image each.
    fn render_blocks(
        &mut self,
        envs: &[EnvView<'_>],
        views: &[ViewSpec],
        per_block: usize,
        fidelity: Fidelity,
        out: &mut ImageBatch,
    ) -> Result<(), RenderError> {
        let t0 = Instant::now();
        let k = self.rig.intrinsics;
        let width = k.width;
        let block_h: u32 = views[..per_block.min(views.len())]
            .iter()
            .map(|v| v.height)
            .sum();
        let blocks = views.len() / per_block.max(1);
        out.reshape(blocks, block_h as usize, width as usize);
        if blocks == 0 {
            return Ok(());
        }
        // Atlas layout: blocks stacked in columns as tall as the device allows.
        let per_col = (self.max_dim / block_h).max(1) as usize;
        let cols = blocks.div_ceil(per_col);
        let rows_used = per_col.min(blocks) as u32 * block_h;
        let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT / TEXEL_BYTES;
        let atlas_w = (cols as u32 * width).div_ceil(align) * align;
        if atlas_w > self.max_dim {
            return Err(RenderError::InvalidBatch(format!(
                "{blocks} images of {width}x{block_h} exceed one {0}x{0} atlas; split the batch",
                self.max_dim
            )));
        }
        if self
            .atlas
            .as_ref()
            .is_none_or(|a| a.width != atlas_w || a.height != rows_used)
        {
            self.atlas = Some(Atlas::new(&self.device, atlas_w, rows_used));
        }

        // Boxes: each env's scene once; views reference their env's range.
        let mut boxes: Vec<BoxGpu> = Vec::new();
        let mut ranges = Vec::with_capacity(envs.len());
        let mut lights = Vec::with_capacity(envs.len());
        for env in envs {
            let list = scene_boxes(env.scene, &self.cfg);
            let look = Appearance::from_seed(
                env.appearance_seed,
                env.scene.platforms.len(),
                self.cfg.materials,
            );
            let start = boxes.len() as u32;
            for (i, b) in list.iter().enumerate() {
                let (kind, material, marker) = match b.kind {
                    BoxKind::Floor => (0, look.floor_material, 0.0),
                    BoxKind::Wall => (1, look.wall_material, 0.0),
                    BoxKind::Platform => {
                        let p = i - 1 - self.cfg.wall_segments as usize;
                        (
                            2,
                            look.platform_materials[p],
                            marker_side(&self.cfg, 2.0 * b.half.x, 2.0 * b.half.y),
                        )
                    }
                };
                boxes.push(BoxGpu {
                    center: [b.center.x, b.center.y, b.center.z, b.yaw],
                    half: [b.half.x, b.half.y, b.half.z, marker],
                    info: [b.id as u32, kind, material, 0],
                });
            }
            ranges.push(start..boxes.len() as u32);
            lights.push(look.lighting);
        }
        let mut gpu_views = Vec::with_capacity(views.len());
        let mut instances: Vec<[u32; 2]> = Vec::new();
        for (vi, v) in views.iter().enumerate() {
            let (block, in_block) = (vi / per_block, vi % per_block);
            let row_in_block: u32 = views[block * per_block..block * per_block + in_block]
                .iter()
                .map(|v| v.height)
                .sum();
            let (col, slot) = (block / per_col, block % per_col);
            let env = &envs[v.env];
            let origin = env.pose.to_env(v.origin_body);
            let l = &lights[v.env];
            gpu_views.push(ViewGpu {
                origin: [origin.x, origin.y, origin.z, env.pose.yaw],
                intr: [k.fx, k.fy, k.cx, v.cy],
                tile: [
                    width as f32,
                    v.height as f32,
                    (col as u32 * width) as f32,
                    (slot as u32 * block_h + row_in_block) as f32,
                ],
                sun_dir: [l.sun_dir[0], l.sun_dir[1], l.sun_dir[2], l.exposure],
                sun: [l.sun[0], l.sun[1], l.sun[2], 0.0],
                ambient: [l.ambient[0], l.ambient[1], l.ambient[2], 0.0],
            });
            let frustum = Frustum {
                origin,
                yaw: env.pose.yaw,
                intr: [k.fx, k.fy, k.cx, v.cy],
                size: [width as f32, v.height as f32],
                near: self.rig.near,
                far: self.rig.far,
            };
            // Platforms first, floor last: front to back, so early depth tests reject most of
            // the floor's hidden fragments.
            instances.extend(
                ranges[v.env]
                    .clone()
                    .rev()
                    .filter(|&b| frustum.may_see(&boxes[b as usize]))
                    .map(|b| [vi as u32, b]),
            );
        }
        let globals = GlobalsGpu {
            atlas: [atlas_w as f32, rows_used as f32],
            near: self.rig.near,
            far: self.rig.far,
            pad0: 0,
            marker_cells: self.cfg.marker_cells,
            pad: [0; 2],
        };
        self.queue
            .write_buffer(&self.globals, 0, bytemuck::bytes_of(&globals));
        let mut grown =
            self.views
                .write(&self.device, &self.queue, bytemuck::cast_slice(&gpu_views));
        grown |= self
            .boxes
            .write(&self.device, &self.queue, bytemuck::cast_slice(&boxes));
        grown |= self
            .instances
            .write(&self.device, &self.queue, bytemuck::cast_slice(&instances));
        if grown || self.bind_group.is_none() {
            self.bind_group = Some(self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("renderer bindings"),
                layout: &self.layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: self.globals.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: self.views.buffer.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 2,
                        resource: self.boxes.buffer.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 3,
                        resource: self.instances.buffer.as_entire_binding(),
                    },
                    wgpu::BindGroupEntry {
                        binding: 4,
                        resource: self.materials.as_entire_binding(),
                    },
                ],
            }));
        }
        let t1 = Instant::now();

        let atlas = self.atlas.as_ref().expect("atlas allocated above");
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("render"),
            });
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("atlas"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &atlas.color_view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: self.rig.far.to_bits() as f64,
                            g: 0.0,
                            b: 0.0,
                            a: 0.0,
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &atlas.depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(match fidelity {
                Fidelity::Low => &self.pipeline_low,
                Fidelity::High => &self.pipeline_high,
            });
            pass.set_bind_group(0, self.bind_group.as_ref(), &[]);
            pass.draw(0..36, 0..instances.len() as u32);
        }
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &atlas.color,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &atlas.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(atlas.bytes_per_row),
                    rows_per_image: Some(atlas.height),
                },
            },
            // Only the tiles' columns: the alignment padding on the right is never read.
            wgpu::Extent3d {
                width: cols as u32 * width,
                height: atlas.height,
                depth_or_array_layers: 1,
            },
        );
        self.queue.submit([encoder.finish()]);
        let slice = atlas.readback.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        rx.recv()
            .map_err(|e| RenderError::Readback(e.to_string()))?
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let t2 = Instant::now();

        {
            let mapped = slice
                .get_mapped_range()
                .map_err(|e| RenderError::Readback(e.to_string()))?;
            let texels: &[[u32; 2]] = bytemuck::cast_slice(&mapped);
            let (w, h) = (width as usize, block_h as usize);
            let plane = w * h;
            let row_texels = atlas.width as usize;
            out.pixels
                .par_chunks_mut(ImageBatch::CHANNELS * plane)
                .zip(out.ids.par_chunks_mut(plane))
                .enumerate()
                .for_each(|(b, (px, ids))| {
                    let (col, slot) = (b / per_col, b % per_col);
                    let (gray, rest) = px.split_at_mut(plane);
                    let (depth, seg) = rest.split_at_mut(plane);
                    let rows = depth
                        .chunks_exact_mut(w)
                        .zip(gray.chunks_exact_mut(w))
                        .zip(seg.chunks_exact_mut(w).zip(ids.chunks_exact_mut(w)));
                    for (y, ((depth, gray), (seg, ids))) in rows.enumerate() {
                        let src_row = (slot * h + y) * row_texels + col * w;
                        unpack_row(&texels[src_row..src_row + w], depth, gray, seg, ids);
                    }
                });
        }
        atlas.readback.unmap();
        let t3 = Instant::now();
        self.stats = RenderStats {
            upload_ms: (t1 - t0).as_secs_f64() * 1e3,
            gpu_ms: (t2 - t1).as_secs_f64() * 1e3,
            unpack_ms: (t3 - t2).as_secs_f64() * 1e3,
            views: views.len(),
            instances: instances.len(),
        };
        Ok(())
    }
}

/// Unpacks one row of atlas texels into the output planes (depth bits; grey, id and the
/// safe-to-land bit in the second word). One pass per plane over equal-length slices: each loop
/// has a single output stream and no bounds checks, so it vectorises, and the texels it reads
/// stay in L1 between the passes.
fn unpack_row(
    texels: &[[u32; 2]],
    depth: &mut [f32],
    gray: &mut [f32],
    seg: &mut [f32],
    ids: &mut [u8],
) {
    let n = texels.len();
    let (depth, gray, seg, ids) = (
        &mut depth[..n],
        &mut gray[..n],
        &mut seg[..n],
        &mut ids[..n],
    );
    for (d, t) in depth.iter_mut().zip(texels) {
        *d = f32::from_bits(t[0]);
    }
    for (g, t) in gray.iter_mut().zip(texels) {
        *g = (t[1] & 0xff) as f32 * (1.0 / 255.0);
    }
    for (s, t) in seg.iter_mut().zip(texels) {
        *s = ((t[1] >> 15) & 1) as f32;
    }
    for (id, t) in ids.iter_mut().zip(texels) {
        *id = ((t[1] >> 8) & 0x7f) as u8;
    }
}
