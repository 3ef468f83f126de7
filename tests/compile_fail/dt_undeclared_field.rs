gr::constraint! {
    pub struct Kern;
    fields { phi, v^i }
    dt psi = v^k d_k phi;
}

fn main() {}
